"""The transport seen by the plant and controller nodes: typed values in, typed values out.

A node never touches frames: it sends ``PlantState``/``ActuatorCommand``/... values and
receives validated ones. ``CanPort`` does that over python-can with the frame codec;
another transport (MAVLink) implements the same ``Port`` protocol.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from hil import e2e
from hil.babble import BabbleMonitor, BabbleSettings
from hil.bus import BusError
from hil.codec import DEFAULT_DBC, Decoder, EncodedFrame, Encoder, FrameIds, LayoutSource
from hil.plausibility import PlausibilitySettings

FrameHook = Callable[[dict[str, Any]], None]
STANDARD_ID_MASK = 0x7FF  # every bit of an 11-bit id: a filter matches that one id
EXTENDED_ID_MASK = 0x1FFFFFFF  # every bit of a 29-bit id


def id_filters(ids: FrameIds, kinds: Iterable[str]) -> list[dict[str, Any]]:
    """python-can filters that pass exactly the frames of ``kinds`` (each in its id's form,
    standard or extended), lowest id first; kinds the layout does not carry have none."""
    by_kind = ids.by_kind()
    keys = sorted((by_kind[k], ids.is_extended(k)) for k in kinds if k in by_kind)
    return [
        {"can_id": can_id, "can_mask": EXTENDED_ID_MASK if ext else STANDARD_ID_MASK, "extended": ext}
        for can_id, ext in keys
    ]


@dataclass(frozen=True)
class Received:
    """A value that passed every check, with its alive counter and arrival time."""

    kind: str
    value: Any
    alive: int
    lost: int
    time: float  # monotonic arrival time, s
    duplicate: bool = False  # a re-sent copy of the last accepted frame (value is None)


class Port(Protocol):
    """What a node sees of its transport: typed values in and out, counts of both."""

    sent: int
    received: int

    def receive(self, timeout: float) -> Received | None: ...
    def send(self, value: Any) -> EncodedFrame | None: ...
    def resend(self, frame: EncodedFrame) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class ReceiveSettings:
    """Everything a receiver refuses, in one place: counters, plausibility, babbling."""

    sequence: e2e.SequenceSettings | Mapping[str, e2e.SequenceSettings] | None = None
    plausibility: PlausibilitySettings | None = None
    babble: BabbleSettings = field(default_factory=BabbleSettings)


class CanPort:
    """Values over a python-can bus, through the E2E frame codec.

    ``accepts`` lists the frame kinds this node consumes; its own kinds (which a
    multicast bus echoes back) are dropped silently. Duplicates of the last accepted frame (a
    peer re-sending after a loss) come back with ``duplicate=True`` so that a lockstep node
    can answer them again; every other rejection is counted in ``decoder.stats`` and
    reported to ``on_frame``. Each accepted kind's id is watched for babbling (more frames
    than its sender sends); onsets are counted in ``babbling`` and reported to ``on_event``,
    as is every (re-)synchronisation onto a new counter sequence (``e2e_sync``).
    ``dbc_path`` is the frame layout of both directions (``hil.codec.frame_layout``: an E2E
    profile's DBC, or a user DBC's mapping).

    With ``kernel_filter`` the bus passes only the accepted kinds' ids: on SocketCAN the
    kernel drops the rest of a busy bus before Python sees a frame (interfaces with hardware
    filters drop them there, the others in python-can), so frames on other ids are neither
    counted nor logged. Without it, every frame on the bus is read, counted and logged.
    """

    def __init__(
        self,
        bus: can.BusABC,
        accepts: Iterable[str],
        ids: FrameIds | None = None,
        on_frame: FrameHook | None = None,
        clock: Callable[[], float] = time.monotonic,
        receive: ReceiveSettings = ReceiveSettings(),
        on_event: FrameHook | None = None,
        dbc_path: LayoutSource = DEFAULT_DBC,
        kernel_filter: bool = True,
    ):
        ids = ids or Encoder(dbc_path=dbc_path).ids
        self.bus = bus
        self.ids = ids
        self.encoder = Encoder(ids, dbc_path)
        self.decoder = Decoder(ids, dbc_path, sequence=receive.sequence, plausibility=receive.plausibility)
        self.accepts = frozenset(accepts)
        self._own_ids = {(i, ids.is_extended(k)) for k, i in ids.by_kind().items() if k not in self.accepts}
        self._monitors = {kind: BabbleMonitor(receive.babble) for kind in self.accepts}
        self.on_frame = on_frame
        self.on_event = on_event
        self.clock = clock
        self.sent = 0
        self.received = 0
        if kernel_filter:
            bus.set_filters(id_filters(ids, self.accepts))

    @property
    def babbling(self) -> dict[str, int]:
        """Babbling onsets per accepted frame kind."""
        return {kind: m.onsets for kind, m in self._monitors.items()}

    def _watch(self, kind: str, now: float, accepted: bool, repeat: bool) -> None:
        monitor = self._monitors.get(kind)
        if monitor is None or repeat:
            return
        change = monitor.frame(now, accepted)
        if change is None or self.on_event is None:
            return
        can_id = getattr(self.ids, kind)
        if change == "start":
            message = (
                f"babbling on 0x{can_id:X} ({kind}): {monitor.rate:.0f} frames/s, more than "
                f"{monitor.settings.factor:g} per genuine frame"
            )
        else:
            message = f"babbling on 0x{can_id:X} ({kind}) ended"
        self.on_event({"time": now, "kind": "babbling", "message": message})

    def _log(self, msg: can.Message, direction: str, kind: str | None, reject: str | None) -> None:
        if self.on_frame is not None:
            self.on_frame(
                {
                    "timestamp": float(msg.timestamp),
                    "id": msg.arbitration_id,
                    "dlc": msg.dlc,
                    "data": bytes(msg.data).hex(),
                    "direction": direction,
                    "kind": kind,
                    "reject": reject,
                }
            )

    def _arrival(self, msg: can.Message) -> float:
        """Monotonic arrival time: the bus timestamp (kernel receive time on SocketCAN) when sane."""
        now = self.clock()
        delay = time.time() - msg.timestamp
        return now - delay if 0.0 <= delay < 1.0 else now

    DRAIN_AFTER_DEADLINE = 64
    """Frames still taken from the queue once ``timeout`` has passed. A flood faster than a
    node can decode must not keep it inside ``receive`` past its deadline (it would never
    send); a bounded drain still finds a genuine frame queued behind a few foreign ones."""

    def receive(self, timeout: float) -> Received | None:
        """Next accepted value (or duplicate) within ``timeout`` s; None when none came."""
        deadline = self.clock() + timeout
        late = 0
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0.0:
                late += 1
                if late > self.DRAIN_AFTER_DEADLINE:
                    return None
            try:
                msg = self.bus.recv(max(0.0, remaining))
            except can.CanError as exc:
                raise BusError(f"bus error while receiving: {exc}") from None
            if msg is None:
                return None
            now = self._arrival(msg)
            if msg.is_error_frame:
                self._log(msg, "rx", None, "error_frame")
                continue
            if (msg.arbitration_id, msg.is_extended_id) in self._own_ids:
                continue
            self.received += 1
            res = self.decoder.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, now)
            self._log(msg, "rx", res.kind, res.reject)
            if res.kind is not None:
                self._watch(res.kind, now, res.ok, res.reject == "stale")
            if res.status == e2e.ADOPTED and self.on_event is not None:
                self.on_event(
                    {
                        "time": now,
                        "kind": "e2e_sync",
                        "message": f"{res.kind}: sequence adopted at alive counter {res.alive}",
                    }
                )
            if res.ok and res.kind in self.accepts:
                return Received(res.kind, res.value, res.alive, res.lost, now)
            if res.reject == "stale" and res.kind in self.accepts:
                return Received(res.kind, None, res.alive, 0, now, duplicate=True)

    def send(self, value: Any) -> EncodedFrame | None:
        """Send ``value``; None (nothing sent) when the frame layout has no frame for it."""
        frame = self.encoder.encode(value)
        if frame is not None:
            self.resend(frame)
        return frame

    def resend(self, frame: EncodedFrame) -> None:
        msg = frame.to_message(time.time())
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise BusError(f"bus error while sending 0x{frame.arbitration_id:X}: {exc}") from None
        self.sent += 1
        self._log(msg, "tx", frame.kind, None)

    def close(self) -> None:
        self.bus.shutdown()
