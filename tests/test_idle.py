"""hil.idle: a worker thread (the log writer, the live publisher) works only inside the control
loop's idle time, never into its wake-up, and is never starved by a loop that does not idle."""

from __future__ import annotations

import threading
import time

import pytest

from hil.idle import FLOOR, MARGIN, Cost, IdleWindow
from hil.log.reader import read_log
from hil.log.recorder import Recorder


def test_the_cost_asks_for_twice_the_longest_piece_lately_and_forgets_a_spike_slowly():
    c = Cost(0.0)
    assert c.room() == FLOOR  # nothing measured yet: the floor
    c.took(0.002)
    assert c.room() == MARGIN * 0.002
    c.took(0.0001)  # a shorter piece does not shrink the estimate at once
    assert abs(c.estimate - 0.002 * 0.999) < 1e-12
    for _ in range(5000):
        c.took(0.0)
    assert c.room() == FLOOR  # a spike forgotten after a few thousand pieces


@pytest.mark.timing
def test_room_before_the_wake_up_is_given_at_once_and_too_little_waits_for_the_next_idle_period(monkeypatch):
    w = IdleWindow(max_hold=10.0)
    w.busy(False, time.monotonic() + 1.0)
    blocked: list[tuple[str, float | None]] = []
    with monkeypatch.context() as m:  # at once: neither a sleep nor a wait on the loop's idle event
        m.setattr(time, "sleep", lambda s: blocked.append(("sleep", s)))
        m.setattr(w._idle, "wait", lambda timeout=None: blocked.append(("wait", timeout)))
        w.wait_room(0.01)
    assert blocked == []

    wake = time.monotonic() + 0.02
    w.busy(False, wake)
    seen: dict[str, float] = {}

    def loop() -> None:  # wakes at `wake`, works 30 ms, then idles for a second
        time.sleep(max(0.0, wake - time.monotonic()))
        w.busy(True)
        seen["busy"] = time.monotonic()
        time.sleep(0.03)
        seen["idle"] = time.monotonic()
        w.busy(False, seen["idle"] + 1.0)

    th = threading.Thread(target=loop)
    th.start()
    w.wait_room(0.05)  # more than the 20 ms left: not before the loop's next idle period
    returned = time.monotonic()
    th.join()
    assert returned >= seen["idle"] >= seen["busy"] + 0.03


def test_a_loop_that_never_idles_holds_a_worker_for_max_hold_then_lets_it_work():
    w = IdleWindow(max_hold=0.02)
    w.busy(True)
    t = time.monotonic()
    done = w.run(lambda: "written", Cost())
    assert done == "written" and time.monotonic() - t >= 0.02


@pytest.mark.timing
def test_the_recorder_writes_no_record_while_the_loop_is_busy_or_within_its_room_of_the_wake_up(tmp_path):
    # A loop of 10 ms periods, busy for the first 2 ms of each, announcing its wake-ups; the
    # writer's every piece of work is checked at its start. max_hold is out of reach, so each
    # start is the window's decision, not a machine's pause.
    rec = Recorder(tmp_path / "idle.mcap", chunk_size=4096)
    rec._window.max_hold = 10.0
    starts: list[tuple[bool, float, float]] = []  # (loop idle, s left before its wake-up, room asked)
    window, real_run = rec._window, rec._window.run

    def checked_run(fn, cost):
        window.wait_room(cost.room())
        starts.append((window._idle.is_set(), window._until - time.monotonic(), cost.room()))
        return real_run(fn, Cost(0.0))  # already waited: run at once, and learn nothing twice

    def learn(fn, cost):  # the real cost estimates still learn from each piece
        t = time.perf_counter()
        try:
            return checked_run(fn, cost)
        finally:
            cost.took(time.perf_counter() - t)

    rec._window.run = learn  # type: ignore[method-assign]
    n = 0
    t0 = time.monotonic()
    for k in range(60):
        rec.loop_busy(True)
        for _ in range(20):  # records of the cycle, queued while busy
            rec.frame({"t": k * 0.01, "id": 0x100, "data": "00" * 8, "dir": "rx", "ok": True})
            n += 1
        rec.cycle({"cycle": k, "t": k * 0.01, "u": 0.0, "mode": "RUN"})
        busy_until = t0 + k * 0.01 + 0.002
        time.sleep(max(0.0, busy_until - time.monotonic()))
        wake = t0 + (k + 1) * 0.01
        rec.loop_busy(False, wake)
        time.sleep(max(0.0, wake - time.monotonic()))
    rec.loop_busy(False)
    rec.close({"test": True})
    assert len(starts) >= n + 60  # every record (and the chunk ends) went through the window
    late = [s for s in starts if not s[0] or s[1] <= s[2]]
    assert late == []
    log = read_log(rec.path)
    assert len(log.cycles) == 60 and log.summary["log_counts"]["/can/frames"] == n
