"""CAN transport: values over a python-can bus through the E2E frame codec (``CanPort``)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from hil.links.base import EventLimiter, FrameHook, Received
from hil.links.can.bus import BusError
from hil.links.can.codec import DEFAULT_DBC, Decoder, EncodedFrame, Encoder, LayoutSource
from hil.links.can.layout import FrameIds
from hil.links.can.slcantcp import batched
from hil.links.can.timebase import DEFAULT_MODE, BusClock, HostStamps
from hil.links.checks import e2e
from hil.links.checks.babble import BabbleMonitor, BabbleSettings
from hil.links.checks.plausibility import PlausibilitySettings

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


# linux/can/error.h: the error class is in the error frame's id, details in its data.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004  # controller problem, data[1]:
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200  # data[6]/data[7]: tx/rx error counters
_ERR_CLASSES = (
    (CAN_ERR_TX_TIMEOUT, "tx timeout"),
    (CAN_ERR_LOSTARB, "lost arbitration"),
    (CAN_ERR_CRTL, "controller problem"),
    (CAN_ERR_PROT, "protocol violation"),
    (CAN_ERR_TRX, "transceiver status"),
    (CAN_ERR_ACK, "no ack"),
    (CAN_ERR_BUSOFF, "bus-off"),
    (CAN_ERR_BUSERROR, "bus error"),
    (CAN_ERR_RESTARTED, "controller restarted"),
)
_CRTL_FLAGS = (
    (CAN_ERR_CRTL_RX_OVERFLOW, "rx overflow"),
    (CAN_ERR_CRTL_TX_OVERFLOW, "tx overflow"),
    (CAN_ERR_CRTL_RX_WARNING, "rx warning"),
    (CAN_ERR_CRTL_TX_WARNING, "tx warning"),
    (CAN_ERR_CRTL_RX_PASSIVE, "rx passive"),
    (CAN_ERR_CRTL_TX_PASSIVE, "tx passive"),
    (CAN_ERR_CRTL_ACTIVE, "active again"),
)
ERROR_FRAME_KINDS = ("bus_off", "error_passive", "restarted", "error_frame")


def decode_error_frame(msg: can.Message) -> tuple[str, str]:
    """(kind, description) of an error frame: kind is one of ``ERROR_FRAME_KINDS``.

    python-can (socketcan) gives the error class in ``arbitration_id`` (the id without
    CAN_ERR_FLAG) and the details in ``data`` as linux/can/error.h lays them out; another
    interface's error frames decode as far as they follow the same layout.
    """
    cls = msg.arbitration_id
    data = bytes(msg.data).ljust(8, b"\0")
    parts = []
    for bit, name in _ERR_CLASSES:
        if cls & bit:
            if bit == CAN_ERR_CRTL:
                flags = [f for b, f in _CRTL_FLAGS if data[1] & b]
                name += f" ({', '.join(flags)})" if flags else ""
            parts.append(name)
    if cls & CAN_ERR_CNT:
        parts.append(f"tx errors {data[6]}, rx errors {data[7]}")
    text = f"error frame 0x{cls:03X}: " + ("; ".join(parts) or "no error class")
    passive = cls & CAN_ERR_CRTL and data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)
    if cls & CAN_ERR_BUSOFF:
        return "bus_off", text
    if passive:
        return "error_passive", text
    if cls & CAN_ERR_RESTARTED:
        return "restarted", text
    return "error_frame", text


HOST_STAMPED = frozenset({"SocketcanBus", "UdpMulticastBus", "VirtualBus", "slcanBus", "SocketCanDaemonBus"})
"""python-can interfaces that stamp frames on this host's own clock: there ``[hil]
bus_timestamps = "auto"`` is ``"host"``. Their stamps hold nothing the read time lacks, and
mapping them only adds the estimator's jitter: a 20 s real-time run over udp against a plant
clock off by 2000 ppm skipped 4-5 states with the mapped stamps, 0 with the read time."""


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
    ``dbc_path`` is the frame layout of both directions (``hil.links.can.codec.frame_layout``: an E2E
    profile's DBC, or a user DBC's mapping).

    With ``kernel_filter`` the bus passes only the accepted kinds' ids: on SocketCAN the
    kernel drops the rest of a busy bus before Python sees a frame (interfaces with hardware
    filters drop them there, the others in python-can), so frames on other ids are neither
    counted nor logged. Without it, every frame on the bus is read, counted and logged.

    Bus faults (``can.CanOperationError`` of a send or receive, a bus-off error frame) are
    counted in ``bus_errors``/``error_frames`` and reported as ``bus_down``/``bus_up`` and
    error-frame events; the port goes on, ``down_for()`` tells the node how long nothing has
    gone through. What python-can's socketcan bus does (python-can 4.6, Linux 6.1, vcan0 in
    the QEMU guest): after ``ip link set vcan0 down`` a blocked ``recv`` raises "Error
    receiving: Network is down [Error Code 100]" once per socket, then blocks and returns
    None as usual; every ``send`` raises "Failed to transmit: Network is down" at once; after
    ``up`` the same socket works again, but a socket that did not notice the down reports
    the old ENETDOWN once, on its next ``recv`` or ``send`` (that frame is not sent). vcan
    never fills its queue (20,000 sends in a row went through) and makes no error frames,
    but it passes error frames that user space sends (CAN_ERR_FLAG) to other sockets.
    Other errors (``can.CanError`` that is not an operation error) end the run (``BusError``).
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
        sleep: Callable[[float], None] = time.sleep,
        arrival: Callable[[can.Message, float], float] | None = None,
        timestamps: str = DEFAULT_MODE,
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
        self.sleep = sleep
        # A frame's arrival: its bus stamp mapped onto this clock (hil.links.can.timebase), or
        # what a replay gives back (hil.diagnose.framereplay: the recorded ones, nothing recomputed).
        host_stamped = type(bus).__name__ in HOST_STAMPED
        if timestamps == "auto" and host_stamped:
            timestamps = "host"
        self.timebase = BusClock(timestamps) if arrival is None else None
        if arrival is None and host_stamped and timestamps == "host":
            # the read time less the stamp's age on the host's clock (a late reader's backlog)
            arrival = HostStamps(self.timebase)  # type: ignore[arg-type]
        self.arrival = arrival or self.timebase
        self._tb_seen = (0, False)  # (steps, consistent) last reported
        self._tb_report = -math.inf  # when the estimate is next reported
        self.sent = 0
        self.received = 0
        self.bus_errors = 0  # sends and receives that failed (bus down, bus-off, queue full)
        self.bus_downs = 0  # times the bus went down (up -> down)
        self.error_frames = dict.fromkeys(ERROR_FRAME_KINDS, 0)
        self.down_reason = ""  # why the bus went down, while it is
        self._down_since: float | None = None
        self._limit = EventLimiter()
        if kernel_filter:
            bus.set_filters(id_filters(ids, self.accepts))
        # python-can's own recv loop, whose software filter (udp_multicast, virtual, slcan and
        # every interface without kernel or hardware filters) ends a recv(0) at the first
        # frame it drops: ``_poll`` reads past those (a late node's drain, ``receive(0)``).
        self._standard_recv = type(bus).recv is can.BusABC.recv

    @property
    def stats(self) -> dict[str, int]:
        """Accepted, lost, held back (sync) and rejected frames by reason (the decoder's counts)."""
        return self.decoder.stats

    @property
    def babbling(self) -> dict[str, int]:
        """Babbling onsets per accepted frame kind."""
        return {kind: m.onsets for kind, m in self._monitors.items()}

    def _watch(self, kind: str, now: float, accepted: bool, data: bytes) -> None:
        monitor = self._monitors.get(kind)
        if monitor is None:
            return
        change = monitor.frame(now, accepted, data)  # re-sends (copies of accepted frames) not counted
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

    BUS_CLOCK_REPORT = 60.0
    """s between ``bus_clock`` events with the bus-timestamp estimate (steps are events of their own)."""

    def _bus_clock(self, now: float) -> None:
        """Report what the bus-timestamp estimate did: a step, consistent or not, every minute the figures."""
        tb = self.timebase
        assert tb is not None
        steps, consistent = self._tb_seen
        self._tb_seen = (tb.steps, tb.consistent)
        if tb.steps != steps and tb.last_step is not None and tb.has_bus_clock:
            self._bus_event(
                "bus_clock_step",
                now,
                f"bus timestamps stepped {'back' if tb.last_step[1] > 0 else 'forward'} by "
                f"{abs(tb.last_step[1]):.6f} s (step {tb.steps}); offset now {tb.offset():+.6f} s",
            )
        if tb.consistent != consistent or now >= self._tb_report:
            self._tb_report = now + self.BUS_CLOCK_REPORT
            if tb.frames > 1:
                self._bus_event("bus_clock", now, tb.describe())

    def _bus_event(self, kind: str, now: float, message: str) -> None:
        if self.on_event is not None and (shown := self._limit(kind, now, message)) is not None:
            self.on_event({"time": now, "kind": kind, "message": shown})

    def _down(self, reason: str) -> None:
        """The bus is down or in error: the first time since it was up, say so."""
        if self._down_since is not None:
            return
        now = self.clock()
        self._down_since, self.down_reason = now, reason
        self.bus_downs += 1
        self._bus_event("bus_down", now, f"bus down: {reason}")

    def _failed(self, reason: str) -> None:
        self.bus_errors += 1
        self._down(reason)

    def _up(self) -> None:
        """A send went through or a frame came: the bus works (again)."""
        if self._down_since is None:
            return
        now = self.clock()
        self._bus_event(
            "bus_up", now, f"bus up again after {now - self._down_since:.3f} s ({self.down_reason})"
        )
        self._down_since, self.down_reason = None, ""

    def down_for(self) -> float:
        """Seconds since the bus went down (nothing sent or received since); 0 while it is up."""
        return self.clock() - self._down_since if self._down_since is not None else 0.0

    def _error_frame(self, msg: can.Message, now: float) -> None:
        kind, text = decode_error_frame(msg)
        self.error_frames[kind] += 1
        self._bus_event(kind, now, text)
        if kind == "bus_off":
            self._down(text)  # up again with the next frame or send that goes through

    def _log(
        self,
        msg: can.Message,
        direction: str,
        kind: str | None,
        reject: str | None,
        mono: float,
        arrival: float | None = None,
        detail: str | None = None,
    ) -> None:
        """One ``/can/frames`` record; ``mono`` (when the port read or sent it) and ``arrival``
        (the time its checks used) let ``hil replay --frames`` feed a node the same frames
        before the same cycles at the same times."""
        if self.on_frame is not None:
            rec = {
                "timestamp": float(msg.timestamp),
                "id": msg.arbitration_id,
                "dlc": msg.dlc,
                "data": bytes(msg.data).hex(),
                "direction": direction,
                "kind": kind,
                "reject": reject,
                "extended": msg.is_extended_id,
                "mono": mono,
            }
            if arrival is not None:
                rec["arrival"] = arrival
            if detail is not None:
                rec["detail"] = detail
            self.on_frame(rec)

    DRAIN_AFTER_DEADLINE = 64
    """Frames still taken from the queue once ``timeout`` has passed. A flood faster than a
    node can decode must not keep it inside ``receive`` past its deadline (it would never
    send); a bounded drain still finds a genuine frame queued behind a few foreign ones."""

    def receive(self, timeout: float) -> Received | None:
        """Next accepted value (or duplicate) within ``timeout`` s; None when none came."""
        deadline = self.clock() + timeout
        late = 0
        failures = 0
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0.0:
                late += 1
                if late > self.DRAIN_AFTER_DEADLINE:
                    return None
            try:
                if remaining > 0.0:
                    msg = self.bus.recv(remaining)
                else:
                    msg, dropped = self._poll(self.DRAIN_AFTER_DEADLINE + 1 - late)
                    late += dropped  # the frames the filter dropped count as frames read late
            except can.CanOperationError as exc:
                # SocketCAN reports an interface going down once per socket (ENETDOWN), then
                # recv blocks as usual: go on waiting, frames flow again once it is up. A bus
                # that keeps failing at once is waited out, not polled in a busy loop.
                self._failed(f"receive failed: {exc}")
                failures += 1
                if failures > 1:
                    self.sleep(max(0.0, deadline - self.clock()))
                    return None
                continue
            except can.CanError as exc:
                raise BusError(f"bus error while receiving: {exc}") from None
            if msg is None:
                return None
            read = self.clock()
            now = self.arrival(msg, read)
            tb = self.timebase
            if tb is not None and (
                now >= self._tb_report or tb.steps != self._tb_seen[0] or tb.consistent != self._tb_seen[1]
            ):
                self._bus_clock(now)
            if msg.is_error_frame:
                self._log(msg, "rx", None, "error_frame", read, now)
                self._error_frame(msg, now)
                continue
            self._up()
            if (msg.arbitration_id, msg.is_extended_id) in self._own_ids:
                continue
            self.received += 1
            data = bytes(msg.data)  # once: the decoder, the counter check and the babbling watch keep it
            res = self.decoder.decode(msg.arbitration_id, data, msg.is_extended_id, now)
            if self.on_frame is not None:  # the log's record, only when someone wants it
                self._log(msg, "rx", res.kind, res.reject, read, now, res.detail)
            if res.detail is not None:  # an implausible frame: which signal, by how much (rate-limited)
                self._bus_event("implausible", now, f"{res.kind} refused as implausible: {res.detail}")
            if res.kind is not None:
                self._watch(res.kind, now, res.ok, data)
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

    def _poll(self, limit: int) -> tuple[can.Message | None, int]:
        """The next frame already queued that passes the bus's filters (None: there is none, or
        ``limit`` frames were dropped before it) and how many the filter dropped.

        ``bus.recv(0)`` returns None as soon as python-can's software filter drops a frame,
        whatever is queued behind it: on udp a node's own frames come back to it, so a plant
        that woke late stopped its drain at its own PlantState with the commands that arrived
        in time still queued behind it, and applied an older one. Here the dropped frames are
        read past, within the drain's bound (``DRAIN_AFTER_DEADLINE`` frames in all: a flood
        must not hold the node)."""
        bus = self.bus
        if not self._standard_recv:  # a bus with a recv of its own (a test's, a replay's)
            return bus.recv(0.0), 0
        for dropped in range(max(1, limit)):
            msg, filtered = bus._recv_internal(0.0)
            if msg is None or filtered or bus._matches_filters(msg):
                return msg, dropped
        return None, max(1, limit)

    def expect(self, kind: str, check: Callable[[Any], bool] | None) -> None:
        """Take only values of ``kind`` that pass ``check`` (``hil.links.can.codec.Decoder.expect``)."""
        self.decoder.expect(kind, check)

    def send(self, value: Any) -> EncodedFrame | None:
        """Send ``value``; None (nothing sent) when the frame layout has no frame for it."""
        frame = self.encoder.encode(value)
        if frame is not None:
            self.resend(frame)
        return frame

    def batch(self) -> _Batch:
        """Frames sent inside go out together where the bus can (an slcan socket: one write, the
        device woken once); a write that fails then is a bus fault as in ``resend`` (the frames
        were counted sent: the receiver's E2E counters tell it what was lost)."""
        return _Batch(self)

    def resend(self, frame: EncodedFrame) -> None:
        """Send ``frame``; on a bus fault it is dropped (counted, not retried: the E2E counter
        of the next frame tells the receiver one was lost)."""
        msg = frame.to_message(time.time())
        try:
            self.bus.send(msg)
        except can.CanOperationError as exc:
            self._failed(f"send failed: {exc}")
            return
        except can.CanError as exc:
            raise BusError(f"bus error while sending 0x{frame.arbitration_id:X}: {exc}") from None
        self._up()
        self.sent += 1
        if self.on_frame is not None:
            self._log(msg, "tx", frame.kind, None, self.clock())

    def close(self) -> None:
        self.bus.shutdown()


class _Batch:
    """``CanPort.batch()``: a plain context manager, as it runs once a state (a generator's
    costs a few us)."""

    __slots__ = ("_inner", "_port")

    def __init__(self, port: CanPort) -> None:
        self._port = port
        self._inner = batched(port.bus)

    def __enter__(self) -> None:
        self._inner.__enter__()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: Any) -> bool:
        try:
            self._inner.__exit__(exc_type, exc, tb)
        except can.CanOperationError as failed:  # the batch's one write
            exc = failed
        if isinstance(exc, can.CanOperationError):
            self._port._failed(f"send failed: {exc}")
            return True
        return False
