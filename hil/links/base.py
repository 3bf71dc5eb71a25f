"""The port: what a node sees of its transport, whatever the transport is.

A node never touches frames or packets: it sends ``PlantState``/``ActuatorCommand``/...
values and receives validated ones. ``hil.links.can.port.CanPort`` does that over python-can
through the CAN frame codec, ``hil.links.mavlink.port.MavlinkPort`` over a MAVLink 2 connection;
nodes, runner and recorder only know this module's ``Port`` (as python-can's ``BusABC``
hides its interface plugins).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, Protocol

FrameHook = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Received:
    """A value that passed every check, with its sequence number and arrival time.

    ``alive`` is what an answer acknowledges (the CAN alive counter, the MAVLink state's
    sample index); ``lost`` how many of the sender's values were missed before this one.
    """

    kind: str
    value: Any
    alive: int
    lost: int
    time: float  # monotonic arrival time, s
    duplicate: bool = False  # a re-sent copy of the last accepted value (value is None)


class Sent(Protocol):
    """What ``Port.send`` returns: enough to send the same thing again and to match its answer."""

    @property
    def kind(self) -> str: ...
    @property
    def alive(self) -> int: ...


class Port(Protocol):
    """Typed values in and out, counts of both.

    A transport fault (the interface down, bus-off, a silent MAVLink peer) is not an error of
    the port's methods: a failed send is dropped, a failed receive returns None; ``down_for``
    says for how long nothing has gone through, and ``down_reason`` why, so that the node
    decides when to give up.
    """

    sent: int
    received: int
    down_reason: str
    # Transport faults, for the summary: times down, failed sends/receives, error frames by kind.
    bus_downs: int
    bus_errors: int
    error_frames: dict[str, int]

    @property
    def stats(self) -> Mapping[str, int]:
        """Counts of what came in: ``accepted``, ``lost`` (missed sequence numbers), and one per
        reject reason (``hil.scenario.criteria.rejected_by_reason`` takes all but accepted/lost/sync)."""
        ...

    @property
    def babbling(self) -> Mapping[str, int]:
        """Onsets of babbling (a sender faster than it should be) per value kind."""
        ...

    def receive(self, timeout: float) -> Received | None: ...
    def expect(self, kind: str, check: Callable[[Any], bool] | None) -> None:
        """Refuse values of ``kind`` that fail ``check`` (counted as ``unexpected``) until the
        next call; None takes all again."""
        ...

    def send(self, value: Any) -> Sent | None: ...
    def batch(self) -> AbstractContextManager[None]:
        """Values sent inside go out together where the transport can (one write)."""
        ...

    def resend(self, sent: Sent) -> None: ...
    def close(self) -> None: ...
    def down_for(self) -> float: ...


class EventLimiter:
    """At most one event per ``interval`` s for each kind; the ones held back are counted
    and said with the next (an error-frame storm or a garbage stream must not flood the log)."""

    def __init__(self, interval: float = 1.0):
        self.interval = interval
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def __call__(self, kind: str, now: float, message: str) -> str | None:
        """The message to report now (with the count held back), or None to hold it back."""
        last = self._last.get(kind)
        if last is not None and now - last < self.interval:
            self._held[kind] = self._held.get(kind, 0) + 1
            return None
        self._last[kind] = now
        held = self._held.pop(kind, 0)
        return f"{message} (+{held} more since the last)" if held else message
