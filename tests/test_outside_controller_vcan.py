"""The outside C ECU (tests/peers/ecu) against ``hil plant`` over a raw SocketCAN socket on vcan0.

The same pair as tests/test_outside_controller.py, with the ECU on ``PF_CAN``/``SOCK_RAW``/
``CAN_RAW`` (kernel filters on 0x120 and 0x122) and the plant on ``--bus socketcan:vcan0``, at
Ts = 0.05 s (a copy of paper_sec5_2.toml with ``ts = 0.05``; the ECU runs with ``--ts 0.05``).
These tests need a ``vcan0``: where there is none they skip, except under
``tests/vm/run-in-vm.sh`` (``HIL_IN_VM=1``) or ``HIL_REQUIRE_SOCKETCAN=1``, where that is a
failure::

    tests/vm/run-in-vm.sh python3 -m pytest -q tests/test_outside_controller_vcan.py
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT
from tests.test_outside_controller import (
    MISTUNE_FAILS_BY_20,
    MISTUNE_SECONDS,
    build_ecu,
    check_clean_loop,
    figures,
    judged,
    refused,
    run_pair,
)
from tests.witness import Pauses, Witness

SEC52 = ROOT / "hil" / "configs" / "paper_sec5_2.toml"
VCAN0 = Path("/sys/class/net/vcan0")
IN_VM = os.environ.get("HIL_IN_VM") == "1"
REQUIRED = IN_VM or os.environ.get("HIL_REQUIRE_SOCKETCAN") == "1"
TS = 0.05
SECONDS = 10  # the emulated guest is slow: the first fault phase and its criterion, max |y| over [8, 10)
STEPS = round(SECONDS / 0.05)
# --idle: the ECU ends this long after the plant's last state (and sends its safe command and STOPPED)
IDLE = 3.0


@pytest.fixture(scope="module", autouse=True)
def require_vcan0() -> None:
    if VCAN0.exists():
        return
    if IN_VM:
        pytest.fail("HIL_IN_VM=1 but there is no vcan0 interface: the VM's vcan setup failed")
    if REQUIRED:
        pytest.fail("HIL_REQUIRE_SOCKETCAN=1 but there is no vcan0 interface here")
    pytest.skip("no vcan0 interface; run under tests/vm/run-in-vm.sh")


@pytest.fixture(scope="module")
def ecu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_ecu(tmp_path_factory)


def ts_config(tmp_path: Path) -> Path:
    """paper_sec5_2 at Ts 0.05 (everything else as shipped: the rate limits are per second)."""
    text, n = re.subn(r"(?m)^ts\s*=\s*0\.01\b", f"ts = {TS}", SEC52.read_text(), count=1)
    assert n == 1, "paper_sec5_2.toml has no [run] ts = 0.01 line to change"
    config = tmp_path / "paper_sec5_2_ts005.toml"
    config.write_text(text)
    return config


def vcan_pair(ecu: Path, tmp_path: Path, *ecu_args: str, seconds: float = SECONDS):
    with Witness(TS) as w:
        r = run_pair(ecu, ("--socketcan", "vcan0", "--ts", str(TS), "--idle", str(IDLE), *ecu_args),
                     (str(ts_config(tmp_path)), "--bus", "socketcan:vcan0", "--duration", str(seconds),
                      "--allow-skip"), tmp_path / "plant.mcap",
                     timeout=150.0 + 2 * seconds)  # fmt: skip
    assert w.pauses is not None
    return r, w.pauses


@pytest.mark.timing
def test_the_outside_ecu_over_raw_socketcan_at_ts_0_05_passes_with_no_frame_refused(
    ecu, tmp_path
):
    r, pauses = vcan_pair(ecu, tmp_path)
    assert r["code"] == 0, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    summary, crit = judged(r)
    print("\nvcan0, Ts 0.05, tuned:", figures(summary, r, pauses))
    check_clean_loop(summary, r, pauses, STEPS)
    assert len(crit) == 6
    judged_ = {name: c for name, c in crit.items() if not c["skipped"]}
    assert list(judged_) == ["max_abs_y over [8, 10) s <= 0.05"], crit  # the rest lie beyond 10 s
    assert judged_["max_abs_y over [8, 10) s <= 0.05"]["passed"] is True
    assert summary["passed"] is True


def check_loop_to_its_end(summary: dict[str, Any], r: dict[str, Any], pauses: Pauses, steps: int) -> None:
    """``check_clean_loop``'s conditions, but the plant may miss the ECU's last answer: one
    held back over Ts/2 at the run's end (the witness's ``half``) reaches the plant after its
    last step (seen in the guest: 399 of 400 commands, one wake-up 63.6 ms late, none over 2 Ts)."""
    st = summary["plant"]
    assert refused(summary) == dict.fromkeys(refused(summary), 0), figures(summary, r, pauses)
    assert st["steps"] == steps and not summary["diverged"], figures(summary, r, pauses)
    assert st["safe_after_start"] <= 6 * pauses.long, figures(summary, r, pauses)
    assert r["ecu_code"] == 0 and r["ecu"]["refused"] == 0 and r["ecu"]["sync"] == 1, r["ecu_stderr"]
    assert r["ecu"]["steps"] >= steps, r["ecu_stderr"]
    end = min(1, pauses.half)
    assert r["ecu"]["commands"] >= st["commands"] >= steps - 6 * pauses.long - end, figures(summary, r, pauses)
    assert st["statuses"] == st["commands"], figures(summary, r, pauses)


@pytest.mark.timing
def test_the_mistuned_outside_ecu_over_raw_socketcan_at_ts_0_05_fails_max_abs_y_once_the_fault_is_on_and_exits_1(
    ecu, tmp_path
):
    # 20 s (400 steps): the windows up to 20 s judged, max |y| over [18, 20) FAILs (a bad
    # tuning, not a bad bus: nothing refused, every step run), the rest beyond 20 s skipped.
    r, pauses = vcan_pair(ecu, tmp_path, "--mistune", seconds=MISTUNE_SECONDS)
    assert r["code"] == 1, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    summary, crit = judged(r)
    print("\nvcan0, Ts 0.05, mistuned:", figures(summary, r, pauses))
    check_loop_to_its_end(summary, r, pauses, round(MISTUNE_SECONDS / TS))
    judged_ = {name for name, c in crit.items() if not c["skipped"]}
    assert judged_ == {"max_abs_y over [8, 10) s <= 0.05", "max_abs_fault_error over [18, 20) s <= 0.1"} | MISTUNE_FAILS_BY_20
    assert {name for name, c in crit.items() if c["judged"] and not c["passed"]} == MISTUNE_FAILS_BY_20
    assert crit["max_abs_y over [18, 20) s <= 0.05"]["value"] > 0.3  # (0.642 at Ts 0.01 over slcan)
    assert summary["passed"] is False
    assert re.search(r"^  FAIL  max_abs_y over \[18, 20\) s ", r["stdout"], re.M), r["stdout"]
