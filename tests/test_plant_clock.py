"""The controller follows a plant whose clock is not its own: deadlines track the state
arrivals, so every state is used once and none is silently skipped."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil.nodes.controller import ControllerNode, PhaseTracker
from hil.nodes.options import ControllerOptions
from tests.conftest import CONFIGS, ROOT
from tests.fakes import FakeClock, ScriptedPlantPort
from tests.netns_guard import require_private_netns
from tests.witness import Pauses, Witness, own_lateness

TS = 0.01
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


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


def run_against_drift(ppm: str, script: Path | None = None) -> tuple[subprocess.CompletedProcess[str], Pauses]:
    """``hil run`` (``python SCRIPT run`` with SCRIPT) for 20 s over udp against a plant clock
    off by ``ppm``, --realtime (SCHED_FIFO where permitted, as root in CI): what this checks is
    the schedule following the plant's clock, not whether a shared machine lends both
    processes a core. Beside it the witness, SCHED_FIFO too."""
    require_private_netns()
    head = [sys.executable, str(script)] if script else [sys.executable, "-m", "hil"]
    with Witness(TS, realtime=True) as w:
        proc = subprocess.run(
            [*head, "run", str(CONFIGS / "paper_sec5_2.toml"), "--bus", "udp", "--duration", "20",
             "--plant-clock-ppm", ppm, "--no-log", "--allow-skip", "--realtime"],
            cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert w.pauses is not None
    return proc, w.pauses


CYCLES = re.compile(
    r"cycles: (\d+) run, (\d+) with a fresh state, (\d+) overrun \(skipped\), (\d+) in SAFE, "
    r"\d+ commands re-sent, (\d+) states skipped"
)


def drift_losses(proc: subprocess.CompletedProcess[str], pauses: Pauses) -> dict[str, str]:
    """What the run lost beyond what the witness's pauses excuse, and hil's own lateness beyond
    the witness's (``Pauses.own_excess``); empty for a run that lost nothing of its own."""
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    m = CYCLES.search(proc.stdout)
    assert m is not None, proc.stdout
    run, fresh, overruns, safe, skipped = map(int, m.groups())
    assert run + overruns == 2000 and proc.stdout.count("FAIL") == 0, out
    # The drift itself costs nothing (exactly 0 in the simulated-clock tests above); in real
    # time what the machine's pauses cost (``Pauses.loss_excess``). The untracked drift's 4
    # skips show in a quiet run, and the simulated-clock tests above catch them exactly.
    lost = pauses.loss_excess(skipped, safe, run - fresh)
    return pauses.own_excess(own_lateness(proc.stdout, proc.stderr)) | lost


@pytest.mark.timing
@pytest.mark.parametrize("ppm", ["2000", "-2000"])
def test_real_time_over_udp_against_a_plant_clock_off_by_2000_ppm_for_20_s_loses_only_what_the_witness_excuses(ppm):
    # Twice the +-1000 ppm a crystal may be off, for a third of the time: the phase slides by
    # one Ts every 5 s, four times in the run, as much as 40 s at 1000 ppm (10-minute runs
    # at 1000 ppm: benchmarks/bench_clock.py).
    proc, pauses = run_against_drift(ppm)
    print(f"\n{ppm} ppm: {CYCLES.search(proc.stdout)[0]}; {own_lateness(proc.stdout, proc.stderr)}; {pauses}")
    assert drift_losses(proc, pauses) == {}, f"{pauses}\n{proc.stdout}{proc.stderr}"
    # Most plant steps wake on time: a median, which the machine's pauses (the witness: a few
    # of 2000 wake-ups) cannot move; a plant loop late by habit (under Ts/2, so never counted
    # above) moves it.
    late = re.search(r"plant: wake lateness: p50 +([\d.]+) +p99 +([\d.]+) +max +([\d.]+) ms; \d+ over Ts/2", proc.stderr)
    assert late is not None, proc.stderr
    assert float(late.group(1)) < 1.0, late.group(0)


@pytest.mark.timing
def test_a_plant_waking_7_ms_late_every_20th_step_fails_the_real_time_check_with_no_pause_to_excuse_it():
    # The mutation (issue 26): hil's own plant loop sleeps 7 ms just before it reads its wake-up
    # every 20th step (tests/late_plant.py), 100 late wake-ups of its own in the run. When the
    # run excused itself with its own late wake-ups, this passed; the witness's pauses do not
    # excuse it, and its own late wake-ups beyond them are named.
    proc, pauses = run_against_drift("2000", script=ROOT / "tests" / "late_plant.py")
    lost = drift_losses(proc, pauses)
    own = own_lateness(proc.stdout, proc.stderr)
    print(f"\nthe late plant: {lost}; {own}; {pauses}")
    assert own.plant is not None and own.plant >= 100  # every 20th of 2000 steps, and any pause's
    # Named twice: its own late wake-ups beyond the witness's, and the states they skipped.
    assert set(lost) == {"plant", "states skipped"}, lost
