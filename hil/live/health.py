"""The ``/hil/health`` figures, from the records a run already makes.

The cycle records come from the log's writer thread (or the live publisher's, without a
log), the health records are made in the publisher's: a lock keeps the window whole.

Counts are the run's so far; lateness, compute time and state age are over the cycles of
the last second of run time. Frames by reason are the port's own counters (the figures of
the run's summary), read when a health record is made.
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Mapping
from typing import Any

from hil.scenario.criteria import NOT_REJECTED

WINDOW_S = 1.0


def _percentile(sorted_values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default), on a sorted list."""
    if len(sorted_values) == 1:
        return sorted_values[0]
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


class Health:
    """Fed the shaped cycle records (``cycle``); ``record()`` is one ``/hil/health`` message."""

    def __init__(self, node: str, ts: float | None = None):
        self.node = node
        self.ts = ts
        self.port: Any = None  # the node's port (``stats``: accepted, lost, reject reasons)
        self.cycles = 0
        self.overruns = 0
        self.safe_cycles = 0
        self.mode: str | None = None
        self.last_cycle: int | None = None
        self.t = 0.0
        self.live_dropped = 0
        # (t, lateness, compute, state_age) of the cycles of the last second
        self._window: collections.deque[tuple[float, float, float, float | None]] = collections.deque()
        self._lock = threading.Lock()

    def cycle(self, rec: Mapping[str, Any]) -> None:
        with self._lock:
            self._cycle(rec)

    def _cycle(self, rec: Mapping[str, Any]) -> None:
        k = rec.get("cycle")
        if isinstance(k, int):
            if self.last_cycle is not None and k > self.last_cycle + 1:
                self.overruns += k - self.last_cycle - 1  # the loop skips whole cycles (ControllerNode)
            self.last_cycle = k
        self.cycles += 1
        self.mode = rec.get("mode", self.mode)
        if self.mode == "SAFE":
            self.safe_cycles += 1
        t = float(rec.get("t", self.t))
        self.t = t
        self._window.append((t, rec.get("lateness", 0.0), rec.get("compute", 0.0), rec.get("state_age")))
        while self._window and self._window[0][0] <= t - WINDOW_S:
            self._window.popleft()

    def frames(self) -> dict[str, Any]:
        stats: dict[str, int] = {}
        port = self.port
        if port is not None:
            for _ in range(3):  # the loop's thread may add a reason meanwhile
                try:
                    stats = dict(port.stats)
                    break
                except RuntimeError:
                    continue
        rejected = {k: int(v) for k, v in stats.items() if k not in NOT_REJECTED and v}
        return {
            "frames_accepted": int(stats.get("accepted", 0)),
            "frames_rejected": sum(rejected.values()),
            "frames_lost": int(stats.get("lost", 0)),
            "rejected": rejected,
        }

    def record(self, wall_time: float) -> dict[str, Any]:
        with self._lock:
            return self._record(wall_time)

    def _record(self, wall_time: float) -> dict[str, Any]:
        out: dict[str, Any] = {"t": self.t, "wall_time": wall_time, "node": self.node}
        if self.cycles:
            out.update(
                mode=self.mode, cycle=self.last_cycle, cycles=self.cycles, overruns=self.overruns,
                safe_cycles=self.safe_cycles,
            )  # fmt: skip
        out.update(self.frames())
        if self._window:
            late = sorted(w[1] for w in self._window)
            comp = sorted(w[2] for w in self._window)
            ages = sorted(w[3] for w in self._window if w[3] is not None)
            first = self._window[0][0]
            out["window"] = min(WINDOW_S, self.t - first + (self.ts or 0.0))
            out["lateness_p50"] = _percentile(late, 50)
            out["lateness_p99"] = _percentile(late, 99)
            out["lateness_max"] = late[-1]
            out["compute_p99"] = _percentile(comp, 99)
            if ages:
                out["state_age_p50"] = _percentile(ages, 50)
                out["state_age_max"] = ages[-1]
        out["live_dropped"] = self.live_dropped
        return {k: v for k, v in out.items() if v is not None}
