"""Replay of the whole decision chain from the raw frames (``hil replay LOG``, the default).

``hil.diagnose.replay`` re-runs the firmware model from each cycle record's x1, x2 and flags: it
proves the firmware model, and takes the node's word for everything before it. This
module takes nothing from the cycle records but *times*: it feeds the received frames of
``/can/frames`` (``/mavlink/frames``) to the real ``ControllerNode`` behind its real port
(``CanPort`` over a python-can bus that yields the recorded frames, ``MavlinkPort`` over a
pipe that does), so that decoding, E2E counters and CRC, plausibility, babbling, the
supervisor (watchdog, SAFE, recovery), the gap logic and the firmware model are the
node's own code, not a copy that could drift from it. What the node sends is captured
and compared with the sent frames of the log, byte for byte, and its mode with the
recorded mode, cycle by cycle.

For that to be exact the log records, besides the frames' bytes:

* each frame's ``mono``: the node's monotonic clock when its port read (rx) or sent (tx)
  it. A frame read at or before a cycle's ``now`` entered that cycle's decision; a frame
  sent from that cycle's ``now`` to the next cycle's went out with that cycle (its command
  and status, and lockstep re-sends answering the plant's copies);
* each received frame's ``arrival``: the time the port's checks and the node's state age
  used (``Received.time``), as the port computed it from the kernel timestamp;
* each cycle's ``now`` (where the state age is measured), ``deadline`` and ``wake``.

The replay gives the node an injected clock that shows exactly those times. Overruns
(cycles skipped by the real-time loop) show as gaps in the cycle numbers and are counted
as the loop counts them: the status frames carry the count.

MAVLink specifics: heartbeats are sent on the wall clock, once a second, and each packet
has a sequence byte, so the replayed port sends a heartbeat where the recorded stream has
one (the bytes of the heartbeat are compared too). A packet the port encoded but could
not send (a heartbeat before the peer was heard, a command while it was gone) used a
sequence number (and a signed stream's signing timestamp) and left no record: where the
next recorded packet's sequence number (timestamp) is ahead of the replayed port's, the
port adopts it (``FrameReplayResult.unsent`` counts such gaps); the packets are then
compared byte for byte, checksum and signature included.

What this proves: from the frames that reached the controller, its software (decoder,
supervisor, firmware) computed exactly the frames it sent. What it cannot: anything about
the plant (its model, its clock, the bus), which this replay only sees as recorded input;
``hil replay --closed-loop`` is about that.
"""

from __future__ import annotations

import math
import tempfile
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can

from hil.diagnose.replay import scenario_from_log
from hil.errors import UserError
from hil.links.base import Received
from hil.links.can.port import CanPort
from hil.links.mavlink.port import MavlinkPort
from hil.links.open import ACCEPTS, receive_settings
from hil.log.recorder import DBC_ATTACHMENT
from hil.nodes.controller import ControllerNode
from hil.nodes.runner import controller_options
from hil.scenario.config import Scenario

__all__ = [
    "FrameDifference",
    "FrameReplay",
    "FrameReplayResult",
    "FramesMissing",
    "frame_replay",
    "missing_fields",
    "scenario_for_frames",
]

#: Fields the frame replay needs, added in hil 0.x: logs from before replay by cycle records only.
CYCLE_NEEDS = ("cycle", "now", "deadline", "wake", "mode")
FRAME_NEEDS = ("mono", "data", "direction")
RX_NEEDS = ("arrival",)
COMMAND = "actuator_command"


class FramesMissing(UserError):
    """The log cannot be replayed from its frames (old log, no frames): one line why."""


class ReplayClock:
    """The node's clock in a replay: it shows the recorded time it is set to."""

    __slots__ = ("t",)

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    def __call__(self) -> float:  # the ports take a plain callable
        return self.t

    def sleep_until(self, deadline: float) -> float:
        self.t = max(self.t, deadline)
        return self.t


class _NoDistribution:
    """Stands in for ``hil.log.stats.Distribution`` where nobody reads the figures."""

    __slots__ = ()

    def add(self, value: float) -> None:
        """Forget ``value``."""


class _Capture:
    """What the replayed node sends, in order: a CAN frame as its id (4 bytes, big-endian)
    and data, a MAVLink packet as its bytes."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []


class ReplayBus(_Capture):
    """A python-can bus (as far as ``CanPort`` uses one) that yields the frames queued
    with ``put`` and keeps what is sent."""

    channel_info = "frame replay"

    def __init__(self, clock: ReplayClock) -> None:
        super().__init__()
        self.clock = clock
        self.queue: deque[tuple[can.Message, float]] = deque()

    def put(self, rec: Mapping[str, Any]) -> None:
        """Queue one recorded rx frame; its ``timestamp`` carries the recorded arrival."""
        data = bytes.fromhex(rec["data"])
        is_error = rec.get("reject") == "error_frame"
        msg = can.Message(
            timestamp=rec["arrival"],
            arbitration_id=rec["id"],
            is_extended_id=bool(rec.get("extended", rec["id"] > 0x7FF)),
            is_error_frame=is_error,
            dlc=rec.get("dlc", len(data)),
            data=data,
            check=False,
        )
        self.queue.append((msg, rec["mono"]))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.queue:
            return None
        msg, mono = self.queue.popleft()
        self.clock.t = mono
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg.arbitration_id.to_bytes(4, "big") + bytes(msg.data))

    def set_filters(self, filters: Any = None) -> None:
        """The recorded frames passed the run's filters already."""

    def shutdown(self) -> None:
        """Nothing to release."""

    @property
    def empty(self) -> bool:
        return not self.queue


class ReplayPipe(_Capture):
    """A MAVLink pipe (``hil.links.mavlink.connections.Pipe`` as ``MavlinkPort`` uses it): each recorded
    rx packet is one read, at its recorded arrival time; writes are kept."""

    def __init__(self, clock: ReplayClock, kind: str) -> None:
        super().__init__()
        self.clock = clock
        self.endpoint = SimpleNamespace(kind=kind)
        self.source = None
        self.queue: deque[tuple[bytes, float, float]] = deque()
        self.arrived = 0.0

    def put(self, rec: Mapping[str, Any]) -> None:
        # A packet from another address than the locked peer never reached the node's codec;
        # the log keeps no addresses, so the replayed port would take it for the peer's.
        if rec.get("reject") == "other_peer":
            return
        self.queue.append((bytes.fromhex(rec["data"]), rec["arrival"], rec["mono"]))

    def wait_readable(self, timeout: float) -> bool:
        return bool(self.queue)

    def read(self) -> bytes:
        if not self.queue:
            return b""
        data, self.arrived, self.clock.t = self.queue.popleft()
        return data

    def arrival(self) -> float:
        return self.arrived

    def write(self, raw: bytes) -> bool:
        self.sent.append(bytes(raw))
        return True

    def answer(self, source: Any) -> None:
        """Where a live pipe would answer: nothing to do."""

    def close(self) -> None:
        """Nothing to release."""

    @property
    def empty(self) -> bool:
        return not self.queue


class ReplayMavlinkPort(MavlinkPort):
    """``MavlinkPort`` whose heartbeats follow the recorded stream instead of the wall clock.

    A heartbeat goes out where the recorded tx stream has one next (``heartbeat_due``), at
    the same point of the port's work (a tick: the start of a receive or a send), so the
    sequence bytes of the packets after it are the recorded ones. Peer-lost judgement is
    left out: it only makes events, never frames.
    """

    heartbeat_due: Callable[[], bool] = staticmethod(lambda: False)  # type: ignore[assignment]
    sync_sequence: Callable[[], None] = staticmethod(lambda: None)  # type: ignore[assignment]

    def _tick(self, now: float) -> None:
        self.sync_sequence()
        while self.heartbeat_due():
            self._write(self.pipe, self.codec.heartbeat())
            self.sync_sequence()


@dataclass(frozen=True)
class FrameDifference:
    """The first cycle whose sent frames or mode differ from the recorded ones."""

    cycle: int
    what: str  # "frame", "mode", "missing" (the replay sent less), "extra" (it sent more)
    kind: str | None  # kind of the first differing frame
    recorded: str  # its hex (or "-")
    replayed: str
    mode_recorded: str
    mode_replayed: str
    command_recorded: str  # the cycle's ActuatorCommand, hex ("-": none sent)
    command_replayed: str
    frames_in: tuple[str, ...]  # the rx frames fed before the cycle, described

    def describe(self) -> str:
        ins = "; ".join(self.frames_in) if self.frames_in else "none"
        head = {
            "frame": f"{self.kind} frame recorded {self.recorded}, replayed {self.replayed}",
            "mode": "mode differs",
            "missing": f"the replayed node did not send the recorded {self.kind} frame {self.recorded}",
            "extra": f"the replayed node sent a {self.kind} frame the log does not have: {self.replayed}",
        }[self.what]
        return (
            f"first difference at cycle {self.cycle}: {head}; mode recorded {self.mode_recorded}, "
            f"replayed {self.mode_replayed}; command recorded {self.command_recorded}, replayed "
            f"{self.command_replayed}; frames in: {ins}"
        )


@dataclass
class FrameReplayResult:
    cycles: int = 0  # cycles replayed (up to and including a difference)
    commands: int = 0  # ActuatorCommand frames the log holds
    identical: int = 0  # of them, byte-identical before the first difference
    frames_in: int = 0
    frames_out: int = 0  # frames the log holds as sent
    transport: str = "can"
    unsent: int = 0  # MAVLink: packets encoded but not sent in the run (adopted sequence gaps)
    difference: FrameDifference | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.difference is None and self.cycles > 0

    def describe(self) -> str:
        if self.difference is None:
            notes = "".join(f"; {n}" for n in self.notes)
            return (
                f"{self.identical}/{self.commands} commands byte-identical, modes identical "
                f"({self.cycles} cycles, {self.frames_in} frames in, {self.frames_out} frames out{notes})"
            )
        return f"{self.identical}/{self.commands} commands byte-identical, then {self.difference.describe()}"


def missing_fields(cycles: Sequence[Mapping[str, Any]], frames: Sequence[Mapping[str, Any]]) -> str | None:
    """Why these records cannot be replayed from their frames, or None when they can."""
    if not cycles:
        return "the log holds no cycle records"
    if not frames:
        return "the log holds no frames (a simulation, or a run logged without them)"
    for name in CYCLE_NEEDS:
        if name not in cycles[0]:
            return f"its cycle records have no '{name}' (a log from before frame replay): replay without --frames"
    for name in FRAME_NEEDS:
        if name not in frames[0]:
            return f"its frame records have no '{name}' (a log from before frame replay): replay without --frames"
    rx = next((f for f in frames if f["direction"] == "rx"), None)
    if rx is not None and any(name not in rx for name in RX_NEEDS):
        return (
            "its received frames have no 'arrival' (a log from before frame replay): replay without --frames"
        )
    return None


def scenario_for_frames(
    attachments: Mapping[str, bytes], log_path: Path, overrides: Sequence[str] = ()
) -> tuple[Scenario, tempfile.TemporaryDirectory[str] | None]:
    """The log's scenario, decoding with the log's own DBC.

    A user DBC (``[hil.dbc]``) is the attached one, written to a temporary directory (kept
    alive by the returned handle). An E2E profile's DBC is this hil's: one that differs
    from the attached copy would not decode the same, which is said in one line.
    """
    dbc = attachments.get(DBC_ATTACHMENT)
    tmp = None
    user_dbc = _user_dbc_file(attachments)
    if user_dbc is not None and dbc is not None:
        tmp = tempfile.TemporaryDirectory(prefix="hil-framereplay-")
        path = Path(tmp.name) / Path(user_dbc).name
        path.write_bytes(dbc)
        overrides = (*overrides, f'hil.dbc.file="{path.as_posix()}"')
    elif dbc is not None:
        probe = scenario_from_log(attachments, log_path, ())
        if probe.hil.dbc_path.read_bytes() != dbc:
            raise FramesMissing(
                f"{log_path}: the attached {DBC_ATTACHMENT} differs from {probe.hil.dbc_path.name} of this "
                "hil: its frames would not decode the same"
            )
    try:
        return scenario_from_log(attachments, log_path, overrides), tmp
    except BaseException:
        if tmp is not None:
            tmp.cleanup()
        raise


def _user_dbc_file(attachments: Mapping[str, bytes]) -> str | None:
    """The ``[hil.dbc] file`` of the attached config, if it names one (read before the
    scenario is built: the file it names need not exist where the log is replayed)."""
    import tomllib

    from hil.log.recorder import CONFIG_ATTACHMENT

    try:
        doc = tomllib.loads(attachments.get(CONFIG_ATTACHMENT, b"").decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return None  # scenario_from_log says what is wrong with it
    table = doc.get("hil", {}).get("dbc") if isinstance(doc.get("hil"), dict) else None
    file = table.get("file") if isinstance(table, dict) else None
    return file if isinstance(file, str) else None


def _describe_rx(rec: Mapping[str, Any]) -> str:
    ident = f"0x{rec['id']:X}" if "id" in rec else str(rec.get("name") or rec.get("msgid"))
    verdict = rec.get("reject") or "ok"
    return f"{ident} {rec.get('kind') or '?'} {rec['data']} ({verdict})"


class FrameReplay:
    """The real ``ControllerNode`` on a replay port, fed a log's frames cycle by cycle.

    ``transport`` "can" or "mavlink"; ``lockstep`` as the run was; ``endpoint_kind`` the
    MAVLink endpoint's kind (udpin/udpout read datagrams; tcp and serial a stream).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        lockstep: bool,
        transport: str = "can",
        controller: str | None = None,
        endpoint_kind: str = "udpin",
    ) -> None:
        self.scenario = scenario
        self.lockstep = lockstep
        self.transport = transport
        self.clock = ReplayClock()
        h = scenario.hil
        accepts = ACCEPTS["controller"]
        self._tx: Sequence[Mapping[str, Any]] = ()
        self._tx_at = 0  # first recorded tx frame of the cycle being compared
        self._sent_base = 0  # first replayed frame of that cycle
        self._phase_end = -math.inf  # recorded frames sent before this time belong to the cycle replayed
        self.unsent = 0  # MAVLink: packets the run encoded but could not send (sequence gaps)
        if transport == "mavlink":
            from dataclasses import replace

            from hil.links.mavlink.codec import MavlinkSettings
            from hil.links.open import mavlink_codec

            settings = scenario.mavlink if scenario.mavlink is not None else MavlinkSettings()
            try:
                key = settings.key()
            except ValueError as exc:
                raise UserError(f"{scenario.path}: [mavlink]: {exc}") from None
            settings = replace(settings, signing_key=key) if key is not None else settings
            self.codec = mavlink_codec(settings, "controller", scenario.ts, lockstep)
            pipe = ReplayPipe(self.clock, endpoint_kind)
            self.link: ReplayBus | ReplayPipe = pipe
            mport = ReplayMavlinkPort(
                pipe,  # type: ignore[arg-type]
                self.codec,
                accepts,
                clock=self.clock,
                arrival=pipe.arrival,
            )
            mport.heartbeat_due = self._heartbeat_due  # type: ignore[method-assign]
            mport.sync_sequence = self._sync_sequence  # type: ignore[method-assign]
            self.port: CanPort | MavlinkPort = mport
        else:
            self.link = ReplayBus(self.clock)
            self.port = CanPort(
                self.link,  # type: ignore[arg-type]
                accepts=accepts,
                ids=h.frame_ids(),
                clock=self.clock,
                receive=receive_settings(scenario, lockstep, accepts),
                dbc_path=h.layout,
                kernel_filter=False,
                arrival=lambda msg, read: msg.timestamp,
            )
        opts = controller_options(scenario, lockstep, None)
        self.node = ControllerNode(scenario.build_controller(controller), self.port, opts, clock=self.clock)
        # The replay reports no timing distributions: keeping them would cost a fifth of its time.
        st = self.node.stats
        st.lateness = st.compute = st.state_age = _NoDistribution()  # type: ignore[assignment]

    # ------------------------------------------------------------------ helpers
    def _heartbeat_due(self) -> bool:
        at = self._tx_at + len(self.link.sent) - self._sent_base
        if at >= len(self._tx):
            return False
        rec = self._tx[at]
        return rec.get("kind") == "heartbeat" and rec["mono"] < self._phase_end

    def _sync_sequence(self) -> None:
        """Adopt the sequence number (and signing timestamp) of the next recorded packet when it
        is ahead: packets encoded but never sent in the run (see the module doc)."""
        at = self._tx_at + len(self.link.sent) - self._sent_base
        if at >= len(self._tx):
            return
        raw = bytes.fromhex(self._tx[at]["data"])
        if len(raw) < 10 or raw[0] != 0xFD:
            return
        mav = self.codec._mav  # the codec's own packer: hil.links.mavlink.codec keeps it private
        gap = (raw[4] - mav.seq) & 0xFF
        if gap:
            mav.seq = raw[4]
            self.unsent += gap
        if raw[2] & 0x01 and len(raw) >= 13:  # MAVLINK_IFLAG_SIGNED
            stamp = int.from_bytes(raw[-12:-6], "little")
            if stamp > mav.signing.timestamp:
                mav.signing.timestamp = stamp

    def _feed(self, frames: Sequence[Mapping[str, Any]]) -> None:
        """Hand ``frames`` to the port and let the node take all of them, in order."""
        link, port, node = self.link, self.port, self.node
        for rec in frames:
            link.put(rec)
        while True:
            r: Received | None = port.receive(0.0)
            if r is not None:
                node._absorb(r)
            elif link.empty and not getattr(port, "_pending", None):
                return

    def _align_signing(self, tx: Sequence[Mapping[str, Any]]) -> None:
        """A signed MAVLink stream: the checker's clock starts where the run's did (else the
        recorded packets are older than the replay's wall clock and refused as replayed)."""
        codec = getattr(self, "codec", None)
        if codec is None or not codec.signing or not tx:
            return
        raw = bytes.fromhex(tx[0]["data"])
        if raw[0] == 0xFD and raw[2] & 0x01:  # MAVLINK_IFLAG_SIGNED
            start = int.from_bytes(raw[-12:-6], "little")
            codec._mav.signing.timestamp = start  # the codec's own signer and checker (private)
            codec._parser.signing.timestamp = start

    # ------------------------------------------------------------------ the replay
    def run(
        self,
        cycles: Sequence[Mapping[str, Any]],
        frames: Sequence[Mapping[str, Any]],
        complete: bool = True,
        overruns_at_end: int | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> FrameReplayResult:
        """Replay ``cycles`` from ``frames`` (one run's, in log order); stop at the first difference.

        ``complete``: the log was finished, so its last frames are the node's shutdown
        (safe command, STOPPED), replayed too. ``overruns_at_end``: the summary's count,
        for the STOPPED status (an overrun can end the loop without a cycle).
        """
        why = missing_fields(cycles, frames)
        if why is not None:
            raise FramesMissing(why)
        rx = [f for f in frames if f["direction"] == "rx"]
        tx = [f for f in frames if f["direction"] == "tx"]
        self._tx = tx
        res = FrameReplayResult(
            commands=sum(1 for f in tx if f.get("kind") == COMMAND),
            frames_in=len(rx),
            frames_out=len(tx),
            transport=self.transport,
        )
        self._align_signing(tx)
        node, clock = self.node, self.clock
        n = len(cycles)
        i_rx = 0
        fed: list[Mapping[str, Any]] = []
        prev_cycle = -1

        def take_rx(until: float) -> list[Mapping[str, Any]]:
            nonlocal i_rx
            j = i_rx
            while j < len(rx) and rx[j]["mono"] <= until:
                j += 1
            part = rx[i_rx:j]
            i_rx = j
            self._feed(part)
            return part

        self._phase_end = cycles[0]["now"]
        fed = take_rx(cycles[0]["now"])  # what came before the first cycle (its sends count with it)
        for idx, rec in enumerate(cycles):
            k = rec["cycle"]
            if k - prev_cycle > 1 and prev_cycle >= 0:
                node.stats.overruns += k - prev_cycle - 1  # the real-time loop skipped them
            prev_cycle = k
            last = idx == n - 1
            next_now = math.inf if last else cycles[idx + 1]["now"]
            self._phase_end = next_now
            clock.t = rec["now"]
            out = node.cycle(k, rec["deadline"], rec["wake"])
            res.cycles += 1
            fed_next = take_rx(next_now)
            if last and complete:
                if overruns_at_end is not None:
                    node.stats.overruns = overruns_at_end
                node._shutdown()
            diff = self._compare(rec, out, next_now, fed, res, cut=last and not complete)
            res.unsent = self.unsent
            if diff is not None:
                res.difference = diff
                return res
            fed = fed_next
            if progress is not None:
                progress(idx + 1, n)
        return res

    def _compare(
        self,
        rec: Mapping[str, Any],
        out: Mapping[str, Any],
        next_now: float,
        fed: Sequence[Mapping[str, Any]],
        res: FrameReplayResult,
        cut: bool = False,
    ) -> FrameDifference | None:
        """Compare this cycle's sent frames (and mode) with the recorded ones.

        ``cut``: the last cycle record of an unfinished log. Frames are logged as they are
        sent and a cycle's record at its end, so a log cut off can hold frames of a cycle
        whose record it lost: those after what this cycle sent are not compared (and not
        counted), and a note says how many."""
        tx, link = self._tx, self.link
        start = self._tx_at
        end = start
        while end < len(tx) and tx[end]["mono"] < next_now:
            end += 1
        replayed = link.sent[self._sent_base :]
        if cut and end - start > len(replayed):
            lost = tx[start + len(replayed) : end]
            end = start + len(replayed)
            commands = sum(1 for f in lost if f.get("kind") == COMMAND)
            res.commands -= commands
            res.notes.append(
                f"{len(lost)} frame(s) sent after the last cycle record ({commands} command(s)) belong to a "
                "cycle the cut lost: not compared"
            )
        recorded = [bytes.fromhex(f["data"]) for f in tx[start:end]]
        if self.transport == "can":
            recorded = [f["id"].to_bytes(4, "big") + r for f, r in zip(tx[start:end], recorded, strict=True)]
        self._tx_at = end
        self._sent_base = len(link.sent)
        mismatch = None
        for i in range(max(len(recorded), len(replayed))):
            a = recorded[i] if i < len(recorded) else None
            b = replayed[i] if i < len(replayed) else None
            if a != b:
                mismatch = i
                break
            if tx[start + i].get("kind") == COMMAND:
                res.identical += 1
        if mismatch is None and rec["mode"] == out["mode"]:
            return None
        kinds = [f.get("kind") for f in tx[start:end]]

        def show(raw: bytes | None) -> str:
            if raw is None:
                return "-"
            return raw[4:].hex() if self.transport == "can" else raw.hex()

        def command(frames: Sequence[bytes], kinds_of: Sequence[str | None]) -> str:
            for raw, kind in zip(frames, kinds_of, strict=False):
                if kind == COMMAND:
                    return show(raw)
            return "-"

        replayed_kinds = self._kinds(replayed)
        if mismatch is None:
            what, kind, a, b = "mode", None, None, None
        else:
            a = recorded[mismatch] if mismatch < len(recorded) else None
            b = replayed[mismatch] if mismatch < len(replayed) else None
            what = "frame" if a is not None and b is not None else ("missing" if b is None else "extra")
            kind = kinds[mismatch] if a is not None else replayed_kinds[mismatch]
        return FrameDifference(
            cycle=rec["cycle"],
            what=what,
            kind=kind,
            recorded=show(a),
            replayed=show(b),
            mode_recorded=str(rec["mode"]),
            mode_replayed=str(out["mode"]),
            command_recorded=command(recorded, kinds),
            command_replayed=command(replayed, replayed_kinds),
            frames_in=tuple(_describe_rx(f) for f in fed),
        )

    def _kinds(self, frames: Sequence[bytes]) -> list[str | None]:
        """The kind of each replayed frame (for the report of a difference)."""
        if self.transport == "can":
            by_id = {v: k for k, v in self.port.ids.by_kind().items()}  # type: ignore[union-attr]
            return [by_id.get(int.from_bytes(raw[:4], "big")) for raw in frames]
        from hil.links.mavlink.port import _describe

        out: list[str | None] = []
        for raw in frames:
            name = _describe(raw)[1]
            out.append(COMMAND if name == "HIL_ACTUATOR_CONTROLS" else name.lower() or None)
        return out


def endpoint_kind(bus: str) -> str:
    """The controller's MAVLink endpoint kind from a log's ``bus`` metadata ("mavlink", "mavlink:tcpin:...")."""
    from hil.links.open import CONTROLLER_ENDPOINT

    text = bus.split(" ", 1)[0]
    _, _, rest = text.partition(":")
    return (rest or CONTROLLER_ENDPOINT).split(":", 1)[0]


def frame_replay(
    cycles: Sequence[Mapping[str, Any]],
    frames: Sequence[Mapping[str, Any]],
    mavlink: Sequence[Mapping[str, Any]],
    attachments: Mapping[str, bytes],
    metadata: Mapping[str, str],
    log_path: Path,
    overrides: Sequence[str] = (),
    *,
    complete: bool = True,
    summary: Mapping[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> FrameReplayResult:
    """Replay one run's records (one log, or the files of a split log joined) from its frames."""
    transport = "mavlink" if mavlink else "can"
    records = mavlink if mavlink else frames
    why = missing_fields(cycles, records)
    if why is not None:
        raise FramesMissing(f"{log_path}: cannot replay from the frames: {why}")
    scenario, tmp = scenario_for_frames(attachments, log_path, overrides)
    try:
        replay = FrameReplay(
            scenario,
            lockstep=metadata.get("lockstep") == "True",
            transport=transport,
            controller=metadata.get("controller") or None,
            endpoint_kind=endpoint_kind(metadata.get("bus", "mavlink")),
        )
        timing = (summary or {}).get("timing") or {}
        overruns = timing.get("overruns") if isinstance(timing, Mapping) else None
        return replay.run(
            cycles,
            records,
            complete=complete,
            overruns_at_end=overruns if isinstance(overruns, int) else None,
            progress=progress,
        )
    finally:
        if tmp is not None:
            tmp.cleanup()
