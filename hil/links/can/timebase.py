"""Bus timestamps mapped onto the host's monotonic clock (``BusClock``), whatever the adapter does.

An adapter stamps each frame on its own clock: SocketCAN and slcan on the host's wall clock
(the kernel's receive time), PCAN, Kvaser, Vector and IXXAT on the adapter's oscillator with
an offset python-can takes once at open. That clock can start anywhere (an offset bug, a
time domain that restarts at 0 on bus-on), runs fast or slow by the oscillator's ppm, steps
(a re-sync, an NTP step of the wall clock, a reset) and may give several frames of one USB
packet one stamp. The host's read time has none of that, but it is late by however long the
frame waited in the adapter, the driver and the process.

``BusClock`` learns the line ``read - stamp = offset + drift * stamp`` as the **lower
envelope** of the points ``(stamp, read - stamp)``: a frame's delay is never negative and
the smallest delay seen is the truest, so the line runs under every point and touches the
least-delayed ones. Per frame (O(1), a few µs in Python):

* a point under the line lowers it (the envelope follows a clock that gains on the host);
* the least-delayed point of each ``WINDOW`` s of reads is kept (the last ``POINTS`` of
  them); at each window's end the drift is the least-squares slope through those minima
  (one pass dropping outliers, a window where every frame was late), and the line is put
  under the lowest of them (the envelope follows a clock that loses on the host);
* a point more than ``STEP`` under the line is a step forward (the stamps jumped ahead):
  the line is moved onto it at once; points more than ``STEP`` over it that stay there,
  level (within ``STEP``), for ``CONFIRM`` s of reads are a step back (a backlog after a
  stall is not level: its delays fall by a period per frame, and ends within a few ms).
  A step restarts the minima, keeps the drift (the oscillator did not change), and is
  counted with its size.

A frame's arrival is its stamp mapped through the line, clamped to [previous arrival, its own
read]: never before the frame before it arrived, never after it was read itself (frames read
at once after a stall, a backlog, keep the arrivals their stamps say).

Modes (``[hil] bus_timestamps``): ``"host"`` takes the read time; ``"bus"`` the mapped stamp,
always; ``"auto"`` (the default) the mapped stamp once the stamps are proven consistent (at
least ``LOCK_POINTS`` windows on one line, a drift within ``MAX_PPM``, no step pending), else
the read time.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

MODES = ("auto", "host", "bus")
DEFAULT_MODE = "auto"


class BusClock:
    """Online offset and drift of bus stamps against the host's monotonic clock; see the module."""

    WINDOW = 1.0  # s of reads per envelope point
    POINTS = 16  # envelope points the drift is fitted over
    STEP = 0.005  # s off the line: a step candidate
    CONFIRM = 0.05  # s of reads a step back must persist, level
    LOCK_POINTS = 2  # windows on one line before "auto" uses the stamps
    # A fitted drift beyond this is no clock, "auto" takes the read time: adapters' crystals
    # are within a few hundred ppm, and a host-stamped bus (SocketCAN) read late under load
    # was fitted at +4904 ppm in the emulated guest (two SJA1000 cards, Ts 0.05, 20 s).
    MAX_PPM = 2000.0

    __slots__ = (
        "_c",
        "_cand",
        "_d",
        "_drift_known",
        "_fitted",
        "_locked",
        "_points",
        "_prev_arrival",
        "_prev_read",
        "_prev_stamp",
        "_r_ref",
        "_s_ref",
        "_u",
        "_u_c",
        "_win_end",
        "_win_u",
        "_win_x",
        "frames",
        "from_stamps",
        "host_stamped",
        "last_step",
        "mode",
        "shared",
        "steps",
    )  # fmt: skip

    def __init__(self, mode: str = DEFAULT_MODE):
        if mode not in MODES:
            raise ValueError(f"bus_timestamps must be one of {', '.join(MODES)}, got {mode!r}")
        self.mode = mode
        self.host_stamped = False  # the stamps are this host's wall clock (``HostStamps`` uses them)
        self.frames = 0
        self.steps = 0
        self.last_step: tuple[float, float] | None = None  # (read, size in s: + stamps went back)
        self.shared = 0  # frames whose stamp equals the one before (a USB packet's frames)
        self.from_stamps = 0  # frames whose arrival came from their stamp
        self._s_ref = self._r_ref = 0.0  # stamps and reads relative to the first frame's
        self._c = 0.0  # the line: x = c + d * (u - u_c), x = read - stamp, u = stamp (relative)
        self._u_c = 0.0
        self._u = 0.0  # the last frame's relative stamp
        self._d = 0.0
        self._prev_read: float | None = None
        self._prev_arrival = float("-inf")
        self._prev_stamp: float | None = None
        self._win_end = 0.0
        self._win_u = 0.0
        self._win_x = float("inf")
        self._points: deque[tuple[float, float]] = deque(maxlen=self.POINTS)
        self._fitted = 0  # points on the current line (since the start or the last step)
        self._cand: list[float] | None = (
            None  # a step back pending: [first read, min x, max x, the line before]
        )
        self._locked = False
        self._drift_known = False

    # ------------------------------------------------------------------ the estimate
    @property
    def locked(self) -> bool:
        """The stamps are proven consistent: "auto" uses them."""
        return self._locked and self._cand is None

    @property
    def consistent(self) -> bool:
        """The stamps lie on one line (a step back may be pending: ``locked`` says both)."""
        return self._locked

    @property
    def has_bus_clock(self) -> bool:
        """False on an interface that stamps frames on this host's wall clock, read in "host"
        mode: its line is the wall clock against the monotonic one, no bus clock, so no
        offset, drift or step of it is reported."""
        return not (self.host_stamped and self.mode == "host")

    @property
    def drift_ppm(self) -> float:
        """How fast the bus clock runs against the host's, ppm (+: the stamps gain)."""
        return (1.0 / (1.0 + self._d) - 1.0) * 1e6

    def offset(self, stamp: float | None = None) -> float:
        """Host monotonic time minus bus stamp, at ``stamp`` (default: the last frame's), s."""
        if self._prev_stamp is None:
            return 0.0
        u = (stamp if stamp is not None else self._prev_stamp) - self._s_ref
        return self._r_ref - self._s_ref + self._c + self._d * (u - self._u_c)

    def summary(self) -> dict[str, Any]:
        """The estimate for a run's summary; without a bus clock (``has_bus_clock``) ``offset_s``,
        ``drift_ppm`` and ``last_step_s`` are None and ``steps`` 0."""
        clock = self.has_bus_clock
        return {
            "mode": self.mode,
            "consistent": self._locked,
            "offset_s": self.offset() if clock else None,
            "drift_ppm": self.drift_ppm if clock else None,
            "steps": self.steps if clock else 0,
            "last_step_s": self.last_step[1] if clock and self.last_step is not None else None,
            "frames": self.frames,
            "from_stamps": self.from_stamps,
            "shared_stamps": self.shared,
        }

    def describe(self) -> str:
        """One line: what the arrivals used and the estimate."""
        used = {"host": "read times", "bus": "bus stamps"}.get(
            self.mode, "bus stamps" if self.locked else "read times"
        )
        if self.frames == 0:
            return f"bus timestamps ({self.mode}): no frames"
        if self.mode == "host":
            # An "offset" of the wall-clock stamps to the monotonic clock would be the
            # difference of two unrelated clocks, not the bus's.
            return f"bus timestamps (host): {self.frames} frames; " + (
                "the interface stamps them on this host's clock: arrivals are the read times less each "
                "stamp's age (no bus clock to estimate)"
                if self.host_stamped
                else "arrivals from read times"
            )
        text = (
            f"bus timestamps ({self.mode}): arrivals from {used}, {self.from_stamps} of {self.frames} "
            f"frames from stamps; bus clock {self.drift_ppm:+.1f} ppm, offset {self.offset():+.6f} s"
        )
        if self.steps:
            text += f", {self.steps} step(s), last {self.last_step[1]:+.6f} s"  # type: ignore[index]
        if self.shared:
            text += f", {self.shared} frames shared a stamp"
        return text

    # ------------------------------------------------------------------ per frame
    def __call__(self, msg: Any, read: float) -> float:
        """The arrival of python-can message ``msg`` read at monotonic ``read`` (``CanPort``'s ``arrival``)."""
        return self.arrival(float(msg.timestamp), read)

    def arrival(self, stamp: float, read: float) -> float:
        """Feed one frame's bus ``stamp`` and host ``read`` time; return its arrival (host monotonic)."""
        if self._prev_stamp is None:
            self._s_ref, self._r_ref = stamp, read
            self._win_end = read + self.WINDOW
        elif stamp == self._prev_stamp:
            self.shared += 1
        self._prev_stamp = stamp
        self._prev_read = read
        self.frames += 1
        u_prev = self._u
        u = self._u = stamp - self._s_ref
        x = (read - self._r_ref) - u
        if self.frames == 1:
            self._c, self._u_c = x, u
        e = x - self._line(u)
        if e < -self.STEP:  # stamps ahead of every delay seen: a step forward (or a late start)
            self._step(read, u, x, x - self._line(u_prev))
            e = 0.0
        elif e > self.STEP:
            cand = self._cand
            if cand is None or x - cand[1] > self.STEP or cand[2] - x > self.STEP:
                self._cand = [read, x, x, self._line(u_prev)]  # not level with the pending one: start again
            else:
                cand[1], cand[2] = min(cand[1], x), max(cand[2], x)
                if read - cand[0] >= self.CONFIRM:
                    self._step(read, u, cand[1], cand[1] - cand[3])
                    e = x - cand[1]
        else:
            self._cand = None
            if e < 0.0:  # under the line: the envelope comes down to it
                self._c += e
                last = self.last_step
                if last is not None and read - last[0] < self.CONFIRM:  # a step's size, settled
                    self.last_step = (last[0], last[1] + e)
                e = 0.0
        if x < self._win_x:
            self._win_u, self._win_x = u, x
        if read >= self._win_end:
            self._close_window(read)
            e = x - self._line(u)
        if self.mode == "host" or (self.mode == "auto" and not self.locked):
            self._prev_arrival = read
            return read
        self.from_stamps += 1
        mapped = min(read, max(read - e, self._prev_arrival))
        self._prev_arrival = mapped
        return mapped

    def _line(self, u: float) -> float:
        """The envelope's read - stamp at relative stamp ``u``."""
        return self._c + self._d * (u - self._u_c)

    def _step(self, read: float, u: float, x: float, size: float) -> None:
        """Move the line onto ``(u, x)``: a step of ``size`` s (+: the stamps went back)."""
        if self._fitted or self._drift_known:  # settling onto the first frames is no step
            self.steps += 1
            self.last_step = (read, size)
        self._c, self._u_c = x, u
        self._cand = None
        self._points.clear()
        self._fitted = 0
        self._win_x = float("inf")
        self._win_end = read + self.WINDOW
        self._locked = self._locked and self._drift_known

    def _close_window(self, read: float) -> None:
        self._win_end = read + self.WINDOW
        if self._win_x == float("inf"):
            return
        self._points.append((self._win_u, self._win_x))
        self._win_x = float("inf")
        self._fitted += 1
        pts = self._points
        d = _slope(pts) if len(pts) >= 2 else None
        if d is not None:
            # One pass without the points far over a first fit (a window where every frame was late).
            c0 = min(x - d * u for u, x in pts)
            kept = [(u, x) for u, x in pts if x - d * u - c0 < 0.5 * self.STEP]
            d2 = _slope(kept) if len(kept) >= 2 else None
            self._d = d2 if d2 is not None else d
            self._drift_known = True
        u_last = pts[-1][0]
        self._c = min(x - self._d * (u - u_last) for u, x in pts)
        self._u_c = u_last
        near = sum(1 for u, x in pts if x - self._c - self._d * (u - u_last) < 0.5 * self.STEP)
        ok = self._drift_known and abs(self.drift_ppm) <= self.MAX_PPM
        self._locked = ok and (near >= self.LOCK_POINTS or self._locked)


def _slope(pts: Any) -> float | None:
    """Least-squares slope of x over u through ``pts``; None when the stamps did not move."""
    n = len(pts)
    mu = sum(u for u, _ in pts) / n
    mx = sum(x for _, x in pts) / n
    suu = sum((u - mu) ** 2 for u, _ in pts)
    if suu < 1e-6:
        return None
    return sum((u - mu) * (x - mx) for u, x in pts) / suu


class HostStamps:
    """Arrivals on an interface that stamps frames on this host's own wall clock (SocketCAN's
    kernel receive time, python-can's udp, slcan and virtual buses): ``BusClock``'s read time
    (``"host"``) less the frame's age on that clock when it was read.

    The read time is when the node got to the frame; a node that woke late reads every frame
    that waited for it at once, and the read time would put each of them after the deadline
    it arrived before (a plant that wakes late must still credit the commands that came in
    time, ``hil.nodes.plant``). The stamp and the wall clock at the read are one clock, so
    their difference needs no estimate. An age out of [0, ``MAX_AGE``] is no host stamp (an
    interface that stamps otherwise, a clock step): the read time stands. Arrivals never go
    back: a frame's is never before the one read before it.
    """

    MAX_AGE = 10.0  # s

    __slots__ = ("_prev", "clock", "wall")

    def __init__(self, clock: BusClock, wall: Callable[[], float] = time.time):
        clock.host_stamped = True
        self.clock = clock
        self.wall = wall
        self._prev = float("-inf")

    def __call__(self, msg: Any, read: float) -> float:
        arrival = self.clock(msg, read)  # the estimate goes on (the summary's bus-clock line)
        age = self.wall() - float(msg.timestamp)
        if 0.0 < age <= self.MAX_AGE:
            arrival = min(read, max(read - age, self._prev))
        self._prev = arrival
        return arrival
