"""A controller hil did not write closes the loop with ``hil plant``: the docs are enough.

``tests/peers/ecu`` is an ECU-style ANNEFTCS controller in C99 (no heap), written by an
engineer outside the project from the published pages only (docs/ecu.md, docs/buses.md,
docs/hostile-bus.md, the DBC, the scenario files; never hil's source). It checks every
PlantState as a careful ECU does (CRC, alive counter window and synchronisation, limits and
rate of change), steps once per accepted state and answers it at once, and here acts as an
SLCAN (Lawicel) device on a TCP socket, which python-can's ``slcan`` interface reaches as
``socket://127.0.0.1:PORT``. The plant judges the run on its true state; so do these tests,
from the plant's MCAP log. tests/test_outside_controller_vcan.py runs the same pair over a
raw SocketCAN socket on vcan0.
"""

from __future__ import annotations

import csv
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hil.log.reader import read_log
from tests.conftest import ROOT, in_ci
from tests.witness import Pauses, Witness

ECU_DIR = ROOT / "tests" / "peers" / "ecu"
CFLAGS = ("-Wall", "-Wextra", "-Werror", "-std=c99", "-O2", "-ffp-contract=off")
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
STEPS = 3000  # paper_sec5_2: 30 s at Ts 0.01
# the receiver's counts that are no refusal
NOT_REFUSED = ("sent", "received", "accepted", "lost", "sync", "babbling_onsets")
# the Sec. 5.2 criteria the mistuned controller fails (its y error is of order c1 f / c2 once the
# fault is on) and those it still passes (no fault before 10 s; x2 bounded; the estimate d_hat
# is a residual of the plant's first equation and does not depend on the tuning)
MISTUNE_FAILS = {
    "max_abs_y over [18, 20) s <= 0.05",
    "max_abs_y over [28, 30) s <= 0.05",
    "rms_y over [22, 30) s <= 0.08",
}
MISTUNE_SECONDS = 20  # the mistuned runs stop once the fault's first criterion has failed
MISTUNE_FAILS_BY_20 = {"max_abs_y over [18, 20) s <= 0.05"}
ECU_SUMMARY = re.compile(
    r"states received (?P<received>\d+) \(accepted (?P<accepted>\d+), held back for sync (?P<sync>\d+), "
    r"lost (?P<lost>\d+)\), refused (?P<refused>\d+) .*?; steps (?P<steps>\d+) .*?commands sent (?P<commands>\d+) "
    r"\(safe (?P<safe>\d+), rate-limited (?P<rate_limited>\d+)\), status (?P<status>\d+); overruns (?P<overruns>\d+), "
    r"SAFE entries (?P<safe_entries>\d+)"
)


def build_ecu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Compile tests/peers/ecu with the system gcc (a failure in CI when there is none).

    ``HIL_ECU_BIN``: a binary built already (tests/run-all.sh builds it on the host for the
    emulated guest, where gcc takes a quarter of a minute), used when newer than every source."""
    prebuilt = os.environ.get("HIL_ECU_BIN")
    if prebuilt and Path(prebuilt).exists():
        newest = max(p.stat().st_mtime for p in ECU_DIR.glob("*.[ch]"))
        if Path(prebuilt).stat().st_mtime >= newest:
            return Path(prebuilt)
    gcc = shutil.which("gcc")
    if gcc is None:
        if in_ci():
            pytest.fail("gcc is missing: the outside ECU (tests/peers/ecu) cannot be built")
        pytest.skip("gcc is not installed: the outside ECU (tests/peers/ecu) is C")
    return compile_ecu(tmp_path_factory.mktemp("ecu") / "ecu", gcc)


def compile_ecu(out: Path | str, gcc: str = "gcc") -> Path:
    """The ECU built into ``out`` (``python3 -c 'from tests.test_outside_controller import
    compile_ecu; compile_ecu("DIR/ecu")'``: tests/run-all.sh, for the guest)."""
    sources = sorted(str(p) for p in ECU_DIR.glob("*.c"))
    r = subprocess.run(
        [gcc, *CFLAGS, "-o", str(out), *sources, "-lm"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return Path(out)


@pytest.fixture(scope="module")
def ecu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_ecu(tmp_path_factory)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_ecu(ecu: Path, *args: str) -> tuple[subprocess.Popen[str], list[str]]:
    """The ECU, once it says it listens (its first stderr lines, returned)."""
    proc = subprocess.Popen([str(ecu), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    head = []
    for _ in range(2):  # "ecu: ANNEFTCS ...", then "ecu: ... listening ..." / "ecu: socketcan on ..."
        line = proc.stderr.readline()
        head.append(line)
        if not line:
            break
    if not any("listening" in line or "socketcan on" in line for line in head):
        proc.kill()
        rest = proc.communicate(timeout=10)[1]
        pytest.fail(f"the ECU did not start: {''.join(head)}{rest}")
    return proc, head


def run_pair(ecu: Path, ecu_args: tuple[str, ...], plant_args: tuple[str, ...], log: Path,
             timeout: float = 120.0) -> dict[str, Any]:  # fmt: skip
    """The ECU started first, then ``hil plant`` (logging to ``log``); both bounded and reaped."""
    ctrl, head = start_ecu(ecu, *ecu_args)
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "plant", *plant_args, "--log", str(log)],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        out, err = plant.communicate(timeout=timeout)
        _, cerr = ctrl.communicate(timeout=15)
    finally:
        for p in (plant, ctrl):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    m = ECU_SUMMARY.search(cerr)
    assert m is not None, "".join(head) + cerr
    return {
        "code": plant.returncode, "stdout": out, "stderr": err, "log": log,
        "ecu_code": ctrl.returncode, "ecu_stderr": "".join(head) + cerr,
        "ecu": {k: int(v) for k, v in m.groupdict().items()},
    }  # fmt: skip


def judged(r: dict[str, Any]) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The plant's summary and its criteria by name, from its MCAP log."""
    summary = read_log(r["log"]).summary
    return summary, {c["criterion"]: c for c in summary["criteria"]}


def refused(summary: dict[str, Any]) -> dict[str, int]:
    return {k: v for k, v in summary["frames"].items() if k not in NOT_REFUSED}


def figures(summary: dict[str, Any], r: dict[str, Any], pauses: Pauses | None) -> str:
    crit = ", ".join(f"{c['metric']}[{c['criterion'].split('[')[1].split(')')[0]})="
                     + ("skipped" if c["skipped"] else f"{c['value']:.6g}") for c in summary["criteria"])  # fmt: skip
    st = summary["plant"]
    return (f"plant exit {r['code']}, ecu exit {r['ecu_code']}; {crit}; steps {st['steps']}, safe after start "
            f"{st['safe_after_start']}, late {st['late_steps']}, late answers {st.get('late_answers')}, commands {st['commands']}, statuses {st['statuses']}; "
            f"frames {summary['frames']}; ecu {r['ecu']}; {pauses}")  # fmt: skip


def check_clean_loop(summary: dict[str, Any], r: dict[str, Any], pauses: Pauses, steps: int) -> None:
    """What every run of the outside ECU must show, tuned or not: no frame refused by either side,
    every step run, the plant's late steps and safe steps only where the machine paused a process
    (the witness)."""
    st = summary["plant"]
    assert refused(summary) == dict.fromkeys(refused(summary), 0), figures(summary, r, pauses)
    assert st["steps"] == steps, figures(summary, r, pauses)
    assert pauses.plant_excess(st) == {}, figures(summary, r, pauses)
    assert not summary["diverged"], figures(summary, r, pauses)
    # the ECU refused nothing and stepped on every state the plant published once started
    assert r["ecu_code"] == 0, r["ecu_stderr"]
    assert r["ecu"]["refused"] == 0, r["ecu_stderr"]
    assert r["ecu"]["steps"] >= steps and r["ecu"]["sync"] == 1, r["ecu_stderr"]
    # every command the ECU sent reached the plant valid (plus any safe ones after the plant's
    # end): a state without one only where the machine paused (the witness) or where the ECU
    # itself stepped a state it read too late to answer (its own count, "overruns": the device's
    # timing, which the rig rides out, not hil's)
    unanswered = 6 * pauses.long + r["ecu"]["overruns"]
    assert r["ecu"]["commands"] >= st["commands"] >= steps - unanswered, figures(summary, r, pauses)
    assert st["statuses"] == st["commands"], figures(summary, r, pauses)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``hil sim paper_sec5_2 --codec --out ref.csv``: the page's offline reference, every step."""
    ref = tmp_path_factory.mktemp("ref") / "ref.csv"
    sim = subprocess.run([sys.executable, "-m", "hil", "sim", "paper_sec5_2", "--codec", "--out", str(ref)],
                         cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert sim.returncode == 0, sim.stdout + sim.stderr
    return ref


def test_the_outside_ecu_reproduces_the_pages_worked_examples_and_every_step_of_hil_sim_to_the_bit(
    ecu, reference
):
    # The page's frames, CRCs, initial weights and first three controller steps ...
    r = subprocess.run([str(ecu), "--selftest"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASS: 0 failure(s)" in r.stdout
    assert sum(line.startswith("ok ") for line in r.stdout.splitlines()) == 41, r.stdout
    # ... and the page's offline check: fed the x1, x2 of `hil sim --codec --out`, every u, s and
    # fault_estimate of the 3000 steps equal to the bit.
    r = subprocess.run([str(ecu), "--replay", str(reference)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{STEPS} rows; differ in u 0, s 0, fault_estimate 0; max |du| 0" in r.stdout, r.stdout


def test_the_outside_ecu_in_lockstep_over_slcan_drives_the_plant_through_hil_sims_3000_steps_exactly(
    ecu, reference, tmp_path
):
    # docs/ecu.md: a lockstep run is bit-identical to `hil sim --codec` for any controller that
    # computes the same commands. Every step's x1 as the bus carries it and every applied u.
    port = free_port()
    r = run_pair(ecu, ("--slcan-listen", str(port), "--lockstep"),
                 ("paper_sec5_2", "--lockstep", "--bus", f"slcan:socket://127.0.0.1:{port}"), tmp_path / "plant.mcap")  # fmt: skip
    assert r["code"] == 0, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    log = read_log(r["log"])
    summary, steps = log.summary, log.plant_steps
    with reference.open() as f:
        ref = list(csv.DictReader(f))
    assert len(steps) == len(ref) == STEPS
    x1_differ = [s["step"] for s, q in zip(steps, ref, strict=True) if round(s["x1"] * 1e5) != round(float(q["x1"]) * 1e5)]
    u_differ = [s["step"] for s, q in zip(steps, ref, strict=True) if round(s["u"] * 1e4) != round(float(q["u"]) * 1e4)]
    assert x1_differ == [] and u_differ == [], (x1_differ[:5], u_differ[:5])
    assert summary["plant"]["safe_steps"] == 0
    assert (
        all(c["passed"] and not c["skipped"] for c in summary["criteria"]) and len(summary["criteria"]) == 6
    )
    # a re-send of a state (an answer later than 0.05 s: a pause of the machine) is answered with a
    # copy, which the plant may refuse as a repeat; nothing else is refused
    others = {k: v for k, v in refused(summary).items() if k not in ("stale", "unexpected")}
    assert others == dict.fromkeys(others, 0), summary["frames"]
    assert r["ecu_code"] == 0 and r["ecu"]["refused"] == _stale(r), r[
        "ecu_stderr"
    ]  # only the plant's re-sends
    print(f"\nslcan, lockstep: {STEPS} steps equal to hil sim --codec; re-sends {summary['plant']['resends']}; "
          f"frames {summary['frames']}; ecu {r['ecu']}")  # fmt: skip


def _stale(r: dict[str, Any]) -> int:
    m = re.search(r"stale (\d+)", r["ecu_stderr"])
    assert m is not None, r["ecu_stderr"]
    return int(m.group(1))


@pytest.mark.timing
def test_the_outside_ecu_over_slcan_passes_all_six_sec5_2_criteria_with_no_frame_refused_and_no_safe_step(
    ecu, tmp_path
):
    port = free_port()
    with Witness(0.01) as w:
        r = run_pair(ecu, ("--slcan-listen", str(port)),
                     ("paper_sec5_2", "--bus", f"slcan:socket://127.0.0.1:{port}"), tmp_path / "plant.mcap")  # fmt: skip
    pauses = w.pauses
    assert pauses is not None
    assert r["code"] == 0, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    summary, crit = judged(r)
    print("\nslcan, tuned:", figures(summary, r, pauses))
    check_clean_loop(summary, r, pauses, STEPS)
    assert len(crit) == 6
    assert all(c["passed"] and not c["skipped"] for c in crit.values()), crit
    assert summary["passed"] is True
    # the figures are those of hil's own controller (docs/ecu.md, the scenarios' reference column),
    # within what a late command may move them
    assert crit["rms_y over [22, 30) s <= 0.08"]["value"] == pytest.approx(0.018835, rel=0.05)
    assert crit["max_abs_y over [8, 10) s <= 0.05"]["value"] < 0.001
    assert crit["max_abs_x2 over [0, 30) s <= 5"]["value"] == pytest.approx(3.1872, rel=0.01)
    assert crit["max_abs_fault_error over [18, 20) s <= 0.1"]["value"] <= 0.0011
    assert re.search(r"^  PASS  rms_y over \[22, 30\) s ", r["stdout"], re.M), r["stdout"]


@pytest.mark.timing
def test_the_mistuned_outside_ecu_over_slcan_fails_max_abs_y_once_the_fault_is_on_and_exits_1(
    ecu, tmp_path
):
    port = free_port()
    with Witness(0.01) as w:
        r = run_pair(ecu, ("--slcan-listen", str(port), "--mistune"),
                     ("paper_sec5_2", "--bus", f"slcan:socket://127.0.0.1:{port}", "--duration", str(MISTUNE_SECONDS)),
                     tmp_path / "plant.mcap")  # fmt: skip
    pauses = w.pauses
    assert pauses is not None
    assert r["code"] == 1, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    summary, crit = judged(r)
    print("\nslcan, mistuned:", figures(summary, r, pauses))
    check_clean_loop(summary, r, pauses, round(MISTUNE_SECONDS / 0.01))  # a bad tuning, not a bad bus
    # 20 s: the windows up to 20 s judged, those beyond skipped with their reason
    judged_ = {name for name, c in crit.items() if not c["skipped"]}
    assert judged_ == {"max_abs_y over [8, 10) s <= 0.05", "max_abs_fault_error over [18, 20) s <= 0.1"} | MISTUNE_FAILS_BY_20
    assert {name for name, c in crit.items() if c["judged"] and not c["passed"]} == MISTUNE_FAILS_BY_20 <= MISTUNE_FAILS
    assert summary["passed"] is False
    assert crit["max_abs_y over [18, 20) s <= 0.05"]["value"] > 0.3  # 0.642 (30 s runs: rms_y [22, 30) 0.528)
    for name in MISTUNE_FAILS_BY_20:
        metric, window = name.split(" <= ")[0].split(" over ")
        assert re.search(rf"^  FAIL  {re.escape(metric)} over {re.escape(window)} ", r["stdout"], re.M), r[
            "stdout"
        ]
    assert re.search(r"^  PASS  max_abs_y over \[8, 10\) s ", r["stdout"], re.M), r["stdout"]
