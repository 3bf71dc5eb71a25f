"""MAVLink transport: the nodes' values over a MAVLink 2 connection (``MavlinkPort``).

The same ``Port`` as over CAN (``hil.links.base``): the plant emulator is the vehicle, the
controller its flight controller, and neither knows which transport it has. What CAN does
with E2E counters, MAVLink does with the sample index each message carries (the state's
``time_usec`` = k Ts, PX4's simulator interface: the simulator owns time): an answer names
the state it answers, a repeated index is a re-sent copy, an older one is stale.

Around the values the port keeps the MAVLink manners: a HEARTBEAT every second; a peer
silent for ``peer_lost_after`` s is lost (an event, then ``down_for`` grows and the node's
``bus_down_timeout`` ends the run, as for a CAN bus that went down); the vehicle mirrors
its attitude to a ground-station endpoint (``gcs``) so that QGroundControl, MAVProxy or
MAVSDK show the loop live. Every packet in and out goes to ``on_frame`` (the MCAP's
``/mavlink/frames``), rejected ones with their reason.

A ``udpin`` end is locked to one peer address: the sender of the first packet that passed
every check of the codec (framing, CRC, signing when on, sysid/compid, values and limits).
Packets from any other address are checked apart (by a second codec, so that they leave
the peer's stream state alone: signing timestamps, the indices commands answer) and never
passed on or answered; those that would have passed are counted ``other_peer``, the others
by their own reason. The lock moves only once the peer has been silent (no accepted packet)
for ``peer_lost_after`` s and another address then sends ``HANDOVER_AFTER`` accepted packets
in a row (an event ``peer_changed``). TCP (one connection at a time) and serial lines are
locked by nature; ``udpout`` sends only to its configured address.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from hil.links.base import EventLimiter, FrameHook, Received
from hil.links.mavlink.codec import REJECT_REASONS, Decoded, MavlinkCodec
from hil.links.mavlink.connections import Pipe

HEARTBEAT_INTERVAL = 1.0  # s, as MAVLink asks of every component
PEER_LOST_AFTER = 3.0  # s of silence before the peer is lost (three missed heartbeats)
RESYNC_BACKWARD = 1000  # an index this far back is a restarted peer, not a stale copy
HANDOVER_AFTER = 3  # accepted packets in a row from a new address, once the peer is lost, to move the lock
OTHER_PEER: str = "other_peer"  # the reject reason of a packet from an address the udpin end is not locked to


@dataclass(frozen=True)
class MavSent:
    """One value sent, and the sample index it went with: a re-send encodes it again with the
    same index (the answer still matches), but as a new packet (a signed stream refuses a
    byte-identical copy as replayed)."""

    kind: str
    alive: int  # the index's 4-bit alive counter, what an answer's ack_alive gives back
    value: Any
    index: int


def _describe(raw: bytes) -> tuple[int | None, str, int | None, int | None]:
    """msgid, name, sysid and compid from a MAVLink 2 packet's header."""
    if len(raw) < 10 or raw[0] != 0xFD:
        return None, "", None, None
    msgid = int.from_bytes(raw[7:10], "little")
    cls = mavlink.mavlink_map.get(msgid)
    return msgid, cls.msgname if cls is not None else "", raw[5], raw[6]


def _address(source: tuple | None) -> str:
    """``host:port`` of a socket address (IPv6 in brackets)."""
    if source is None:
        return "none"
    host, port = source[0], source[1]
    return f"[{host}]:{port}" if ":" in str(host) else f"{host}:{port}"


def _same(a: tuple, b: tuple) -> bool:
    """The same socket address (host and port; IPv6's flow and scope left out)."""
    return a[0] == b[0] and a[1] == b[1]


class MavlinkPort:
    """Values over a MAVLink byte pipe (``hil.links.mavlink.connections.Pipe``) through ``MavlinkCodec``.

    ``accepts`` lists the value kinds this node consumes. ``gcs``: a second pipe (the
    vehicle's ground-station mirror) that gets HEARTBEAT and ATTITUDE; what comes back on it
    is read and dropped (only the loop's peer may send values).
    """

    DRAIN_AFTER_DEADLINE = 64  # packets still taken once the timeout has passed (see CanPort)

    def __init__(
        self,
        pipe: Pipe,
        codec: MavlinkCodec,
        accepts: Iterable[str],
        on_frame: FrameHook | None = None,
        on_event: FrameHook | None = None,
        clock: Callable[[], float] = time.monotonic,
        gcs: Pipe | None = None,
        peer_lost_after: float = PEER_LOST_AFTER,
        arrival: Callable[[], float] | None = None,
    ):
        self.pipe = pipe
        self.codec = codec
        self.accepts = frozenset(accepts)
        self.on_frame = on_frame
        self.on_event = on_event
        self.clock = clock
        # When the data just read arrived: the clock, or a replay's recorded time (hil.diagnose.framereplay).
        self.arrival = arrival or clock
        self.gcs = gcs
        self.peer_lost_after = peer_lost_after
        self.sent = 0
        self.received = 0
        self.unsent = 0  # packets that could not go out (no peer yet, peer gone)
        self.down_reason = ""
        self.accepted = 0
        self.lost = 0
        self.peer_losses = 0
        self._pending: deque[tuple[Decoded, float]] = deque()
        self._last_index: dict[str, int] = {}
        self._expect: dict[str, Callable[[Any], bool]] = {}
        self._heard: float | None = None  # last packet from the peer
        self._lost = False
        self._next_heartbeat = self.clock()
        self._limit = EventLimiter()
        self._datagram = pipe.endpoint.kind in ("udpin", "udpout")  # a packet never spans two
        # udpin: the one address answered and listened to (see the module doc)
        self._locking = pipe.endpoint.kind == "udpin"
        self.peer_address: tuple | None = None
        self.peer_changes = 0
        self._peer_heard: float | None = None  # last accepted packet from peer_address
        self._candidate: tuple | None = None  # after a loss: the address earning the hand-over
        self._streak = 0  # its accepted packets in a row
        self._stranger: MavlinkCodec | None = None  # checks packets of other addresses

    # ------------------------------------------------------------------ bookkeeping
    def _event(self, kind: str, message: str) -> None:
        if self.on_event is not None and (shown := self._limit(kind, self.clock(), message)) is not None:
            self.on_event({"time": self.clock(), "kind": kind, "message": shown})

    def _log(
        self,
        d: Decoded | None,
        raw: bytes,
        direction: str,
        kind: str | None,
        reject: str | None,
        arrival: float | None = None,
    ) -> None:
        """One ``/mavlink/frames`` record; ``mono`` (when the port took or wrote the packet) and
        ``arrival`` (rx) let ``hil replay --frames`` feed a node the same packets before the
        same cycles at the same times."""
        if self.on_frame is None:
            return
        msgid, name, sysid, compid = (d.msgid, d.name, d.sysid, d.compid) if d is not None else _describe(raw)
        rec = {
            "timestamp": time.time(),
            "msgid": msgid,
            "name": name,
            "sysid": sysid,
            "compid": compid,
            "data": raw.hex(),
            "direction": direction,
            "kind": kind,
            "reject": reject,
            "mono": self.clock(),
        }
        if arrival is not None:
            rec["arrival"] = arrival
        self.on_frame(rec)

    def _write(
        self, pipe: Pipe, packets: Iterable[tuple[str, bytes]] | Iterable[bytes], log: bool = True
    ) -> bool:
        ok = True
        for item in packets:
            kind, raw = item if isinstance(item, tuple) else (None, item)
            if pipe.write(raw):
                if log and pipe is self.pipe:
                    self.sent += 1
                    self._log(None, raw, "tx", kind, None)
            else:
                ok = False
                if pipe is self.pipe:
                    self.unsent += 1
        return ok

    def _tick(self, now: float) -> None:
        """Heartbeats when due; the ground-station side drained; the peer's silence judged."""
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_INTERVAL
            self._write(self.pipe, self.codec.heartbeat())
            if self.gcs is not None:
                self._write(self.gcs, self.codec.heartbeat(), log=False)
                # A ground station's requests (a few a second: MAVSDK's HOME_POSITION, PING)
                # have nothing here to set: dropped once a second, not on every receive, so
                # the loop's hot path makes no extra system call for them.
                while self.gcs.read():
                    continue
        if self._heard is not None and not self._lost and now - self._heard > self.peer_lost_after:
            self._lost = True
            self.peer_losses += 1
            self.down_reason = f"no MAVLink message from the peer for {self.peer_lost_after:g} s"
            self._event("peer_lost", f"peer lost: {self.down_reason}")

    def _heard_peer(self, now: float) -> None:
        if self._lost:
            self._event("peer_back", f"peer back after {now - self._heard:.3f} s")  # type: ignore[operator]
            self._lost, self.down_reason = False, ""
        self._heard = now

    def down_for(self) -> float:
        """Seconds since the peer was lost (silent past ``peer_lost_after``); 0 while it talks."""
        if not self._lost or self._heard is None:
            return 0.0
        return self.clock() - self._heard - self.peer_lost_after

    # ------------------------------------------------------------------ receive
    def _take(self, d: Decoded, now: float) -> Received | None:
        self.received += 1
        if d.reject is not None:
            self._log(d, d.raw, "rx", d.kind, d.reject, now)
            return None
        self._heard_peer(now)
        if d.kind not in self.accepts or d.value is None:
            self._log(d, d.raw, "rx", d.kind, None, now)
            return None
        check = self._expect.get(d.kind)
        if check is not None and not check(d.value):
            self.codec.stats["unexpected"] = self.codec.stats.get("unexpected", 0) + 1
            self._log(d, d.raw, "rx", d.kind, "unexpected", now)
            return None
        seq = d.index if d.kind != "actuator_command" else d.value.cycle
        last = self._last_index.get(d.kind)
        if last is not None and seq == last:
            self._log(d, d.raw, "rx", d.kind, "repeated", now)
            return Received(d.kind, None, d.alive, 0, now, duplicate=True)
        if last is not None and last - RESYNC_BACKWARD < seq < last:
            self.codec.stats["stale"] = self.codec.stats.get("stale", 0) + 1
            self._log(d, d.raw, "rx", d.kind, "stale", now)
            return None
        lost = seq - last - 1 if last is not None and seq > last else 0
        if last is not None and seq < last:
            self._event("mavlink_sync", f"{d.kind}: index went back from {last} to {seq}: a restarted peer")
        self._last_index[d.kind] = seq
        self.accepted += 1
        self.lost += lost
        self._log(d, d.raw, "rx", d.kind, None, now)
        return Received(d.kind, d.value, d.alive, lost, now)

    def expect(self, kind: str, check: Callable[[Any], bool] | None) -> None:
        """Take only values of ``kind`` that pass ``check``; the others are counted ``unexpected``."""
        if check is None:
            self._expect.pop(kind, None)
        else:
            self._expect[kind] = check

    def receive(self, timeout: float) -> Received | None:
        """Next accepted value (or duplicate) within ``timeout`` s; None when none came."""
        deadline = self.clock() + timeout
        late = 0
        while True:
            now = self.clock()
            self._tick(now)
            while self._pending:
                d, arrived = self._pending.popleft()
                r = self._take(d, arrived)
                if r is not None:
                    return r
            remaining = deadline - now
            if remaining <= 0.0:
                late += 1
                if late > self.DRAIN_AFTER_DEADLINE:
                    return None
            wait = min(max(0.0, remaining), max(0.0, self._next_heartbeat - now))
            if not self.pipe.wait_readable(wait):
                if remaining <= 0.0:
                    return None
                continue
            data = self.pipe.read()
            arrived = self.arrival()
            source = self.pipe.source if self._locking else None
            if source is not None and self.peer_address is not None and not _same(source, self.peer_address):
                self._from_other(data, source, arrived)
                continue
            for d in self.codec.feed(data, datagram=self._datagram):
                if d.reject is None and source is not None:
                    if self.peer_address is None:  # the first packet that passed every check: lock
                        self.peer_address = source
                        self.pipe.answer(source)
                    self._peer_heard = arrived
                self._pending.append((d, arrived))

    # ------------------------------------------------------------------ the locked peer (udpin)
    def _checker(self) -> MavlinkCodec:
        """A codec like the peer's, for other addresses' packets (its stream state apart)."""
        if self._stranger is None:
            c = self.codec
            ts = c.ts_us / 1e6
            try:
                self._stranger = MavlinkCodec(
                    c.settings, c.role, ts, c.plausibility, c.lockstep, tuple(self.accepts)
                )
            except (KeyError, TypeError):
                self._stranger = MavlinkCodec(c.settings, c.role, ts, c.plausibility, c.lockstep)
        return self._stranger

    def _from_other(self, data: bytes, source: tuple, arrived: float) -> None:
        """A datagram from an address the port is not locked to: checked, counted, logged,
        dropped; once the peer is lost, a run of accepted packets moves the lock there."""
        peer_lost = self._peer_heard is None or arrived - self._peer_heard > self.peer_lost_after
        stats = self.codec.stats
        for d in self._checker().feed(data, datagram=True):
            self.received += 1
            if d.reject is not None:
                stats[d.reject] = stats.get(d.reject, 0) + 1
                self._log(d, d.raw, "rx", d.kind, d.reject, arrived)
                if self._candidate is not None and _same(source, self._candidate):
                    self._streak = 0
                continue
            stats[OTHER_PEER] = stats.get(OTHER_PEER, 0) + 1
            self._log(d, d.raw, "rx", d.kind, OTHER_PEER, arrived)
            if not peer_lost:
                self._candidate, self._streak = None, 0
                self._event(
                    OTHER_PEER,
                    f"packet from {_address(source)} refused: the link is locked to {_address(self.peer_address)}",
                )
                continue
            if self._candidate is None or not _same(source, self._candidate):
                self._candidate, self._streak = source, 0
            self._streak += 1
            if self._streak >= HANDOVER_AFTER:
                self._hand_over(source, arrived)
                return  # the rest of the datagram is dropped: the peer's stream starts with the next

    def _hand_over(self, source: tuple, arrived: float) -> None:
        old = self.peer_address
        silent = arrived - self._peer_heard if self._peer_heard is not None else float("nan")
        self.peer_address, self._peer_heard = source, arrived
        self._candidate, self._streak = None, 0
        self.pipe.answer(source)
        self._last_index.clear()  # a new peer, a new sequence of indices
        self.peer_changes += 1
        self._event(
            "peer_changed",
            f"MAVLink peer moved from {_address(old)} to {_address(source)} after {silent:.3f} s of "
            f"silence and {HANDOVER_AFTER} accepted packets",
        )

    # ------------------------------------------------------------------ send
    def send(self, value: Any) -> MavSent:
        """Send ``value`` (the vehicle's states also to the ground station as ATTITUDE)."""
        # A due heartbeat first: encoded after the value but sent before it, it would carry the
        # newer signing timestamp, and the peer would refuse the value as replayed.
        self._tick(self.clock())
        packets = self.codec.encode(value)
        index = self.codec.last_index
        self._write(self.pipe, packets)
        if self.gcs is not None and packets[0][0] == "plant_state":
            self._write(self.gcs, self.codec.telemetry(value, index), log=False)
        return MavSent(packets[0][0], index & 0xF, value, index)

    def resend(self, sent: MavSent) -> None:  # type: ignore[override]
        self._write(self.pipe, self.codec.encode(sent.value, sent.index))

    def batch(self) -> contextlib.AbstractContextManager[None]:
        """Each message goes out as it is sent (a datagram each)."""
        return contextlib.nullcontext()

    def close(self) -> None:
        self.pipe.close()
        if self.gcs is not None:
            self.gcs.close()

    @property
    def stats(self) -> dict[str, int]:
        """``accepted``, ``lost`` and rejected packets by reason (the codec's and stale indices)."""
        reasons = (*REJECT_REASONS, OTHER_PEER, "unexpected", "stale")
        rejected = {reason: self.codec.stats.get(reason, 0) for reason in reasons}
        return {"accepted": self.accepted, "lost": self.lost, **rejected}

    def silence_hint(self) -> str:
        """Why no value came through although packets did: the rejects, with what to check."""
        rejected = {
            r: n for r, n in self.codec.stats.items() if (r in REJECT_REASONS or r == OTHER_PEER) and n
        }
        if not rejected or self.accepted:
            return ""
        text = ", ".join(f"{r} {n}" for r, n in rejected.items())
        if "bad_signature" in rejected or "replayed" in rejected:
            why = "the peer signs with another key: give both ends the same [mavlink] signing_key_file"
        elif "unsigned" in rejected:
            why = "the peer does not sign: give it the same [mavlink] signing_key_file"
        elif set(rejected) == {OTHER_PEER}:
            why = "they came from another address than the peer's (the udpin end is locked to one)"
        else:
            why = "check the peer's [mavlink] sysid/compid and Ts"
        return f"{sum(rejected.values())} MAVLink packets received, all rejected ({text}): {why}"

    @property
    def babbling(self) -> dict[str, int]:
        return {}  # MAVLink has no per-id sender to judge; floods show as rejects

    @property
    def bus_downs(self) -> int:
        return self.peer_losses

    @property
    def bus_errors(self) -> int:
        return self.unsent

    @property
    def error_frames(self) -> dict[str, int]:
        return {}
