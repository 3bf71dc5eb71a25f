"""The control loop's idle time, lent to the threads that share its interpreter.

The log writer (``hil.log.recorder``) and the live publisher (``hil.live.session``) run in
the loop's process and need the interpreter lock to encode a record. A thread that holds it
when the loop's deadline comes makes the loop wait for it (up to the switch interval: with
the writer merely deferring while the loop was inside a cycle, the default log cost the
loop 0.4-0.5 ms of wake lateness at p99). So the loop says not only when it goes idle but
until when (its next wake-up), and a worker starts a piece of work only when that piece,
as long as the longest of its kind lately took, ends before the loop wakes. It then waits
for the loop's next idle period, on an event, which leaves the interpreter to the loop.

A loop that gives no wake-up time (lockstep, which waits for the plant's next state) lends
its whole wait. A worker that finds no room for ``max_hold`` s works anyway: the log is
never starved by a loop that is always busy; it then costs that loop what it did before.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

MAX_HOLD = 0.005  # s a worker defers to the loop before it works anyway (progress is guaranteed)
FLOOR = 1e-4  # s of room a piece of work asks for at least: a thread switch and then some
DECAY = 0.999  # per piece of work: the cost estimate forgets a spike over a few thousand pieces
MARGIN = 2.0  # the room asked for, in units of the estimate (a piece may take longer than the last)


class Cost:
    """What one kind of work (a record, a chunk's end, a file's end) lately took at most."""

    __slots__ = ("estimate",)

    def __init__(self, initial: float = FLOOR) -> None:
        self.estimate = initial

    def room(self) -> float:
        """The idle time this work asks for before it starts."""
        return max(FLOOR, MARGIN * self.estimate)

    def took(self, seconds: float) -> None:
        self.estimate = max(seconds, self.estimate * DECAY)


class IdleWindow:
    """The loop's side is ``busy(flag, until)``; a worker's is ``run(fn, cost)``."""

    def __init__(self, max_hold: float = MAX_HOLD) -> None:
        self.max_hold = max_hold
        self._idle = threading.Event()
        self._idle.set()  # no loop has said otherwise
        self._until = math.inf  # time.monotonic() of the loop's next wake-up, while idle

    def busy(self, busy: bool, until: float | None = None) -> None:
        """The loop is inside a cycle (``True``), or idle until ``until`` (``time.monotonic()``
        seconds; ``None``: until something arrives, as in lockstep)."""
        if busy:
            self._idle.clear()
        else:
            self._until = math.inf if until is None else until
            self._idle.set()

    def wait_room(self, room: float) -> None:
        """Return once the loop is idle with more than ``room`` s before it wakes, or after
        ``max_hold`` s of waiting."""
        idle = self._idle
        if idle.is_set() and self._until - time.monotonic() > room:
            return  # the common case, at once
        give_up = time.monotonic() + self.max_hold
        while True:
            now = time.monotonic()
            if now >= give_up:
                return
            if idle.is_set():
                left = self._until - now
                if left > room:
                    return
                # Too close to the loop's wake-up: sleep past it (the loop is then inside its
                # cycle) and wait for its next idle period.
                time.sleep(min(max(left, 0.0) + FLOOR, give_up - now))
            else:
                idle.wait(give_up - now)

    def run(self, fn: Callable[[], T], cost: Cost) -> T:
        """``fn()`` inside the loop's idle time; its duration updates ``cost``."""
        self.wait_room(cost.room())
        t = time.perf_counter()
        try:
            return fn()
        finally:
            cost.took(time.perf_counter() - t)
