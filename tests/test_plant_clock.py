"""The controller follows a plant whose clock is not its own: deadlines track the state
arrivals, so every state is used once and none is silently skipped."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import pytest

from hil.nodes.controller import ControllerNode, PhaseTracker
from hil.nodes.options import ControllerOptions
from tests.conftest import CONFIGS, ROOT
from tests.fakes import FakeClock, ScriptedPlantPort
from tests.netns_guard import require_private_netns
from tests.pauses import SAFE_PER_PAUSE, pauses

TS = 0.01


def trajectory(k: int) -> tuple[float, float]:
    # Bounded, as the scripted plant ignores the commands; the ISMC below has no estimator
    # to drift on an open loop over ten minutes.
    return 0.5 * math.sin(k * TS), 0.5 * math.cos(k * TS)


def run_against_plant_clock(sec52, ppm: float, cycles: int, tracker=PhaseTracker):
    clock = FakeClock()
    port = ScriptedPlantPort(clock, TS * (1 + ppm * 1e-6), trajectory)  # states at k * its period
    records = []
    node = ControllerNode(
        sec52.build_controller("ismc"), port, ControllerOptions(ts=TS, cycles=cycles), clock=clock,
        on_cycle=records.append,
    )  # fmt: skip
    import hil.nodes.controller as cn

    original = cn.PhaseTracker
    cn.PhaseTracker = tracker  # type: ignore[misc]
    try:
        node.run()
    finally:
        cn.PhaseTracker = original  # type: ignore[misc]
    return node.stats, records


@pytest.mark.parametrize("ppm,cycles", [(1000.0, 60_000), (-1000.0, 60_000), (5000.0, 10_000), (-5000.0, 10_000)])
def test_a_long_run_against_a_plant_clock_off_by_ppm_uses_every_state_once(sec52, ppm, cycles):
    stats, records = run_against_plant_clock(sec52, ppm, cycles=cycles)  # 60,000 cycles: 10 min
    assert stats.safe_cycles == 0 and stats.skipped_states == 0 and stats.overruns == 0
    assert stats.stepped == cycles  # one fresh state per cycle, each used
    assert not any(r["restart"] for r in records[1:])  # no derivative restart after the first
    ages = [r["state_age"] for r in records[100:]]  # after the loop has settled
    assert max(ages) == pytest.approx(0.5 * TS, abs=5e-4) and min(ages) == pytest.approx(0.5 * TS, abs=5e-4)


class FixedSchedule(PhaseTracker):
    """The schedule of the controller's clock alone, for comparison."""

    def next_deadline(self, deadline: float, arrival: float | None) -> float:
        return deadline + self.period


def test_without_tracking_the_same_plant_clocks_leave_cycles_without_a_state_or_skip_states(sec52):
    # 0.1 % of 6,000 periods: the phase slides through 6 whole periods.
    slow, _ = run_against_plant_clock(sec52, 1000.0, cycles=6000, tracker=FixedSchedule)
    assert slow.stepped == 5994 and slow.skipped_states == 0  # 6 cycles found no fresh state
    fast, _ = run_against_plant_clock(sec52, -1000.0, cycles=6000, tracker=FixedSchedule)
    assert fast.skipped_states == 6  # 6 states were replaced before any cycle used them


def test_tracker_period_estimate_converges_to_the_plant_period():
    tr = PhaseTracker(TS, 0.25 * TS)
    period = TS * 1.001
    deadline = 0.25 * TS
    for k in range(2000):
        deadline = tr.next_deadline(deadline, k * period)
    assert tr.period == pytest.approx(period, rel=1e-9)
    assert deadline - (2000 * period + 0.25 * TS) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.timing
@pytest.mark.parametrize("ppm", ["2000", "-2000"])
def test_real_time_over_udp_against_a_plant_clock_off_by_2000_ppm_for_20_s(ppm):
    # Twice the +-1000 ppm a crystal may be off, for a third of the time: the phase slides by
    # one Ts every 5 s, four times in the run, as much as 40 s at 1000 ppm (10-minute runs
    # at 1000 ppm: benchmarks/bench_clock.py). --realtime (SCHED_FIFO where permitted, as root
    # in CI): what this checks is the schedule following the plant's clock, not whether a
    # shared machine lends both processes a core.
    require_private_netns()
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(CONFIGS / "paper_sec5_2.toml"), "--bus", "udp",
         "--duration", "20", "--plant-clock-ppm", ppm, "--no-log", "--allow-skip", "--realtime"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"cycles: (\d+) run, (\d+) with a fresh state, (\d+) overrun \(skipped\), (\d+) in SAFE, "
                  r"\d+ commands re-sent, (\d+) states skipped", proc.stdout)  # fmt: skip
    assert m is not None, proc.stdout
    run, fresh, overruns, safe, skipped = map(int, m.groups())
    out = proc.stdout + proc.stderr
    # The drift itself costs nothing (exactly 0 in the simulated-clock tests above). In real
    # time a step of either process woken over half a period late lands two states in one
    # period (one skipped), and one held back over 3 Ts puts a few cycles in SAFE: each such
    # pause is reported (tests/pauses.py), and a quiet run (none) loses nothing. A
    # stale-command bug (SAFE for good) or a schedule lost for good (hundreds skipped) stays
    # outside these bounds however many pauses the machine had; the untracked drift's 4 skips
    # show in a quiet run, and the simulated-clock tests above catch them exactly.
    p = pauses(proc.stdout, proc.stderr)
    assert skipped <= p + 2 and safe <= SAFE_PER_PAUSE * p, f"{p} pauses\n{out}"
    # A cycle without a fresh state is one whose state came early (counted as skipped), one in
    # SAFE, the first, or a rare lost datagram.
    assert run + overruns == 2000 and run - fresh <= skipped + safe + 5, out
    assert proc.stdout.count("FAIL") == 0
    # The plant reports how late its own steps woke (a step over half a period late is what
    # lands two states in one controller period); most wake on time.
    late = re.search(r"plant: wake lateness: p50 +([\d.]+) +p99 +([\d.]+) +max +([\d.]+) ms; \d+ over Ts/2", proc.stderr)
    assert late is not None, proc.stderr
    assert float(late.group(1)) < 1.0, late.group(0)
