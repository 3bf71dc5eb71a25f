from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from hil.nodes.clock import collection_paused_blocks
from hil.scenario.config import Scenario, load_scenario
from tests.leftovers import Snapshot

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def sec52() -> Scenario:
    return load_scenario(CONFIGS / "paper_sec5_2.toml")


@pytest.fixture(scope="session")
def sec51() -> Scenario:
    return load_scenario(CONFIGS / "paper_sec5_1_ismc.toml")


# --------------------------------------------------------------------------------------
# The skip guard (issue 16): in CI (CI=true, as GitHub Actions, GitLab and most runners set
# it) a test or module that skips for a reason not listed here is a failure, so a green CI
# run cannot hide a test that did not run. Skips outside CI are unchanged. A reason matches
# when one of these strings is part of it; tests/test_skip_guard.py checks the guard.

ALLOWED_CI_SKIPS: dict[str, str] = {
    # tests/test_socketcan.py without a vcan0: tests/run-all.sh runs that module on a host
    # vcan0 (HIL_REQUIRE_SOCKETCAN=1) or in the QEMU guest (HIL_IN_VM=1), where this skip is a
    # failure, and leaves it out of the namespace suite; HIL_REQUIRE_VM=1 makes a run without it red.
    "no vcan0 interface; run under tests/vm/run-in-vm.sh": "the SocketCAN tests run on vcan0 or in the guest",
    # tests/test_cli_run.py: what `--bus auto` says without a vcan0 can only be seen where there is none.
    "vcan0 exists here: auto picks it": "the no-vcan0 message needs a host without vcan0",
    # tests/test_real_can.py: two real CAN controllers, in the guest under HIL_VM_CAN_CARDS=2
    # (where their absence is a failure); no CI runner has them.
    "no can0 and can1 (real CAN controllers)": "real CAN hardware",
    # tests/test_mavlink_peers.py: MAVProxy and MAVSDK are no pip dependency of the test extra;
    # .ci/run installs them and sets HIL_REQUIRE_PEERS=1, which turns this skip into a failure.
    "is not installed (tests/peers/install-peers.sh)": "third-party MAVLink peers",
    # tests/test_live.py: Node and @foxglove/ws-protocol; .ci/run runs npm ci --prefix tests/live
    # and sets HIL_REQUIRE_PEERS=1, which turns this skip into a failure.
    "is not installed (npm ci --prefix tests/live)": "a Foxglove client no one here wrote",
    # tests/test_scenario_limits.py: the summary of the mutation cases, when -k left them out.
    "the mutation cases did not run in this session (-k)": "a test deselected by -k",
}


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1")


def _skip_reason(report: pytest.TestReport | pytest.CollectReport) -> str:
    longrepr = report.longrepr
    text = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
    return text.removeprefix("Skipped: ")


def _fail_unexplained_skip(report: pytest.TestReport | pytest.CollectReport) -> None:
    if not (report.skipped and in_ci()) or hasattr(report, "wasxfail"):  # an xfail is no skip
        return
    reason = _skip_reason(report)
    if any(allowed in reason for allowed in ALLOWED_CI_SKIPS):
        return
    report.outcome = "failed"
    report.longrepr = (
        f"skipped in CI (CI={os.environ.get('CI')}) for a reason not allowed in tests/conftest.py "
        f"ALLOWED_CI_SKIPS: {reason}"
    )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):
    report = yield
    _fail_unexplained_skip(report)
    return report


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector: pytest.Collector):
    report = yield  # a module-level skip or importorskip skips the whole module here
    _fail_unexplained_skip(report)
    return report


# --------------------------------------------------------------------------------------
# No loop outlives its test. A loop thread left waiting (a simulated bus whose other side
# failed, a node never stopped) keeps its collection_paused block open: the collector stays
# off for every later test of the worker, and tests of the collector, of memory and of
# timing there fail for a cause elsewhere. This names the test that left it.

LOOP_END_GRACE = 5.0  # s: a run's threads may still be leaving their loops as its test returns
BLAMED: set[tuple[str, int]] = set()  # threads and children a test was failed for: not again at its module's end


@pytest.fixture(autouse=True)
def _no_loop_left_running():
    before = collection_paused_blocks()
    alive = Snapshot.now()
    yield
    deadline = time.monotonic() + LOOP_END_GRACE
    while collection_paused_blocks() > before and time.monotonic() < deadline:
        time.sleep(0.01)
    left = collection_paused_blocks() - before
    # Threads (a live server, a recorder's writer, a node) and child processes (a plant, a
    # firmware, QEMU) the test started and did not end; a module's fixtures are looked at when
    # the module ends (below), with what they started before the test excluded here. Looked at
    # (and blamed on this test) before either assertion, so that no later test is blamed.
    behind = alive.left(max(0.0, deadline - time.monotonic()), BLAMED)
    assert left <= 0, f"{left} loop(s) still running {LOOP_END_GRACE} s after the test (collection_paused open)"
    assert not behind, f"left running {LOOP_END_GRACE} s after the test: {', '.join(behind)}"


@pytest.fixture(scope="module", autouse=True)
def _no_fixture_left_running():
    """What a module's fixtures started and left running once the module is done."""
    alive = Snapshot.now()
    yield
    behind = alive.left(LOOP_END_GRACE, BLAMED)
    assert not behind, f"left running {LOOP_END_GRACE} s after the module's fixtures ended: {', '.join(behind)}"
