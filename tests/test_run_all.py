"""tests/run-all.sh, the README's test command: the SocketCAN tests run wherever it runs, and a
path on which they would not run is an error when HIL_REQUIRE_VM=1.

The vcan0 path is taken here with ``HIL_NET_SYSFS`` pointing at a directory holding a
``vcan0`` entry: this machine's kernel has no SocketCAN, so the tests then run on this host
and must fail (no usable vcan0), where before they were skipped and the command went green.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUN_ALL = ROOT / "tests" / "run-all.sh"


def _run_all(env: dict[str, str], *args: str, timeout: float = 170) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("HIL_") and k != "PYTEST_ADDOPTS"}
    return subprocess.run(
        ["sh", str(RUN_ALL), *args], env={**clean, **env}, capture_output=True, text=True, timeout=timeout
    )


def test_skipping_the_guest_while_requiring_the_socketcan_tests_fails_before_any_test() -> None:
    proc = _run_all({"HIL_REQUIRE_VM": "1", "HIL_SKIP_VM": "1"}, "tests/test_layout.py")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "HIL_SKIP_VM=1 with HIL_REQUIRE_VM=1: the SocketCAN tests would not run" in proc.stderr
    assert "== the suite but its timing tests" not in proc.stdout  # stopped before the suite


def test_without_require_skipping_the_guest_runs_the_suite_and_says_so() -> None:
    proc = _run_all({"HIL_SKIP_VM": "1"}, "tests/test_layout.py")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "== HIL_SKIP_VM=1: SocketCAN tests skipped (no vcan0 here)" in proc.stdout
    assert re.search(r"\b8 passed\b", proc.stdout), proc.stdout


def test_a_host_with_vcan0_runs_the_socketcan_tests_there_and_none_of_them_skips(tmp_path: Path) -> None:
    (tmp_path / "vcan0").mkdir()
    # HIL_SKIP_VM=1: test_real_can.py's guest left out (it would come after these, which fail first).
    proc = _run_all({"HIL_NET_SYSFS": str(tmp_path), "HIL_SKIP_VM": "1"}, "tests/test_layout.py")
    out = proc.stdout + proc.stderr
    assert "== vcan0 exists here: the SocketCAN tests run on this host" in proc.stdout
    # No real vcan0 behind the entry: every SocketCAN test fails, none skips, the command is red.
    assert proc.returncode != 0, out
    summary = proc.stdout.strip().splitlines()[-1]
    # the vcan0 fixtures fail each of the 10 tests of test_socketcan.py and the outside ECU's 2 on vcan0
    assert re.search(r"^12 errors\b", summary), summary
    assert "skipped" not in summary and "passed" not in summary, summary
    assert "HIL_REQUIRE_SOCKETCAN=1 but there is no vcan0 interface here" in proc.stdout
    assert "== the suite but its timing tests" not in proc.stdout  # the suite does not run after a red SocketCAN stage


def test_a_host_with_vcan0_still_needs_the_guest_for_the_sja1000_tests_and_skipping_it_is_an_error_when_required(
    tmp_path: Path,
) -> None:
    (tmp_path / "vcan0").mkdir()
    proc = _run_all({"HIL_NET_SYSFS": str(tmp_path), "HIL_SKIP_VM": "1", "HIL_REQUIRE_VM": "1"}, "tests/test_layout.py")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "HIL_SKIP_VM=1 with HIL_REQUIRE_VM=1: tests/test_real_can.py would not run" in proc.stderr
    assert "== vcan0 exists here" not in proc.stdout  # refused before any test ran
    assert "== the suite but its timing tests" not in proc.stdout
