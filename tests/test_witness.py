"""The witness (tests/witness.py): its units, what it reads of hil's figures, and that it sees a
pause it is given."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.witness import OWN_SLACK, OwnLateness, Pauses, Witness, own_lateness

TS = 0.01


def test_a_pause_counts_once_over_half_and_in_the_periods_a_catching_up_loop_would_run_late():
    p = Pauses(TS, 1000, [0.007, 0.036, 0.021])
    assert (p.half, p.long, p.over(0.03)) == (3, 2, 1)
    # 7 ms: one late step; 36 ms: the steps due 36, 26, 16 and 6 ms before its end; 21 ms: 21
    # and 11 ms (1 ms is on time).
    assert p.periods == 1 + 4 + 2
    assert p.missed == 0 + 3 + 2  # a loop that skips what it missed: floor(x / Ts)
    assert p.skipped(0.25) == 0 and Pauses(TS, 10, [0.6]).skipped(0.25) == 2
    assert p.held == pytest.approx(0.064)


def test_hils_own_lateness_beyond_the_witnesss_plus_the_slack_is_named():
    p = Pauses(TS, 2000, [0.007, 0.034])  # half 2, periods 1 + 3, missed 3
    assert p.own_excess(OwnLateness(controller=2 + OWN_SLACK, plant=4 + OWN_SLACK, overruns=3 + OWN_SLACK)) == {}
    assert p.own_excess(OwnLateness(plant=100)) == {"plant": f"100 > 4 + {OWN_SLACK}"}
    assert set(p.own_excess(OwnLateness(controller=6, plant=None, overruns=7))) == {"controller", "overruns"}


def test_what_a_run_lost_beyond_its_pauses_is_named():
    quiet = Pauses(TS, 2000, [])
    assert quiet.loss_excess(skipped=2, safe=0, unfed=7) == {}  # the drift's allowance and the first cycle's
    assert quiet.loss_excess(skipped=4, safe=1, unfed=11) == {
        "states skipped": "4 > 2", "cycles in SAFE": "1 > 0", "cycles without a fresh state": "11 > 10",
    }  # fmt: skip
    paused = Pauses(TS, 2000, [0.034])  # half 1, periods 3, long 1
    assert paused.loss_excess(skipped=6, safe=6, unfed=17) == {}
    assert paused.delay_excess("lost", 1.03, 1.0) == {} and paused.delay_excess("lost", 1.04, 1.0) == {
        "lost": "1.04 > 1.00 + 0.03 s"
    }


def test_hils_figures_are_read_from_a_runs_output_each_where_printed():
    stdout = (
        "cycles: 2000 run, 1900 with a fresh state, 4 overrun (skipped), 0 in SAFE, 0 commands re-sent, 99 states skipped\n"
        "wake lateness: p50 0.000  p99 0.029  max 2.445 ms; 1 over Ts/2\n"
    )
    stderr = "plant: wake lateness: p50 0.088  p99 7.191  max 7.636 ms; 100 over Ts/2\n"
    assert own_lateness(stdout, stderr) == OwnLateness(controller=1, plant=100, overruns=4)
    assert own_lateness("", stderr) == OwnLateness(plant=100)
    alone = "steps: 500 run, ...\nwake lateness: p50 0.088  p99 7.191  max 7.636 ms; 25 over Ts/2\n"
    assert own_lateness("", plant=alone) == OwnLateness(plant=25)  # hil plant's own summary
    assert own_lateness(stdout, plant=alone) == OwnLateness(controller=1, plant=25, overruns=4)
    with pytest.raises(AssertionError, match="no wake lateness"):
        own_lateness("nothing here", "")


@pytest.mark.timing
def test_the_witness_sees_a_100_ms_stop_it_is_given_as_a_wake_up_over_90_ms_late():
    with Witness(TS) as w:
        assert w._proc is not None
        time.sleep(0.3)
        os.kill(w._proc.pid, signal.SIGSTOP)  # the machine holding a process back for 100 ms
        time.sleep(0.1)
        os.kill(w._proc.pid, signal.SIGCONT)
        time.sleep(0.3)
    p = w.pauses
    assert p is not None and p.wakes > 0
    assert p.over(0.1 - TS) >= 1, str(p)  # late by the stop, less at most the period it fell in
    assert p.worst >= 0.1 - TS and p.policy == "SCHED_OTHER", str(p)
