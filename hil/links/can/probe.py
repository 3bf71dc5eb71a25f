"""Bring-up of a real bus: listen without sending, and say what is on it (``hil probe``).

``probe(bus, duration, ...)`` reads every frame for ``duration`` s (no filters, no send:
not a data frame, not an error frame, not a remote request) and returns a ``ProbeReport``:

* every id seen, with its frames, rate (frames/s over its own first-to-last read) and DLCs;
* per message of the frame layout (the built-in DBC or a scenario's ``[hil.dbc]``): present,
  invalid (frames came, none passed length and CRC) or missing, and its E2E status: CRC
  ok/bad (the layout's CRC over the data id and payload), frames the layout refuses
  (length, non-finite or invalid values), and the alive counter's steps: in sequence
  (+1), repeated (0) or jumps (anything else);
* the bus timestamps' clock against the host's: ``msg.timestamp`` (what the interface
  stamps: the kernel's receive time on SocketCAN, the adapter's oscillator plus an offset
  taken at open on PCAN, Kvaser, Vector, IXXAT) against the read time. The fit is the
  lower envelope of ``host - stamp`` over the window (the smallest delays are the truest:
  every other frame waited in a queue): the Theil-Sen line through the smallest delay of
  each twentieth of the window (``lower_envelope``). It gives ``offset_s`` (stamp
  minus host wall clock at the window's start) and ``drift_ppm`` (how fast the stamps run
  against the host: + faster); ``spread_ms`` is the largest distance of the per-10-ms
  minima above the line (a step, a re-sync or a long stall shows here); ``batched`` counts
  frames that share the stamp of the frame before (an adapter's USB packet), ``backwards``
  stamps earlier than the one before (a time-domain reset). This is the probe's own small
  fit, for a report; a node maps arrivals with ``hil.links.can.port``'s rules;
* the interface: python-can's ``bus.state`` where the interface reports one (the base
  class always says ACTIVE: that is not reported), and for SocketCAN ``ip -details
  -statistics link show DEV`` read and parsed (state, error counters, bitrate, restarts,
  rx/tx errors, drops, overruns); error frames received, by kind.

Nothing here prints; ``hil.cli.probe`` does.
"""

from __future__ import annotations

import collections
import itertools
import math
import re
import shutil
import statistics
import subprocess
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from hil.links.can.bus import BusError
from hil.links.can.codec import DEFAULT_DBC, LayoutSource, frame_layout
from hil.links.can.layout import FrameIds, _RejectError
from hil.links.can.port import decode_error_frame
from hil.values import KINDS

VALUE_NAMES = {
    "plant_state": "PlantState",
    "actuator_command": "ActuatorCommand",
    "fault_truth": "FaultTruth",
    "controller_status": "ControllerStatus",
}
ROLE_NEEDS = {"controller": ("plant_state",), "plant": ("actuator_command",)}
"""The kinds a node of that role cannot run without; both roles: every kind the layout carries."""

BUCKET = 0.01  # s: one clock point (the smallest delay) per bucket of reads
STAMPS_SPREAD_MS = 100.0  # a larger spread (a step, a reset): rates from the read times
SEGMENTS = 20  # parts of the window whose smallest delays the clock line is fitted through
RECV_SLICE = 0.1  # s: longest single recv, so the window ends on time on a silent bus
IP_TIMEOUT = 3.0  # s for `ip` to answer
_COUNTER_MODULO = 16


# --------------------------------------------------------------------------- results


@dataclass
class IdReport:
    id: int
    extended: bool
    frames: int
    rate_hz: float | None  # None: one frame only
    dlc: list[int]
    kind: str | None  # the layout's kind on this id, None: not in the layout
    remote: int = 0  # remote-request frames (counted in frames)


@dataclass
class CounterReport:
    in_sequence: int = 0
    repeated: int = 0
    jumps: int = 0


@dataclass
class MessageReport:
    kind: str
    value: str  # hil's name of the value: PlantState, ...
    message: str  # the layout's (DBC) message name
    id: int
    extended: bool
    status: str  # "present" | "invalid" | "missing"
    frames: int = 0
    valid: int = 0  # frames that passed length, CRC and value checks
    rate_hz: float | None = None
    e2e: bool = True  # the layout has CRC and alive counter for it
    crc_ok: int = 0
    crc_bad: int = 0
    wrong_length: int = 0
    refused: dict[str, int] = field(default_factory=dict)  # value checks: reason -> frames
    counter: CounterReport = field(default_factory=CounterReport)
    required: bool = False

    def problem(self, duration: float) -> str:
        """Why a required message is not usable ("" when it is present)."""
        where = f"{self.value} (0x{self.id:X}{', extended' if self.extended else ''})"
        if self.status == "missing":
            return f"{where}: no frame in {duration:g} s"
        if self.status == "invalid":
            why = [f"{n} {name}" for name, n in (("bad CRC", self.crc_bad), ("wrong length", self.wrong_length))
                   if n]  # fmt: skip
            why += [f"{n} {reason}" for reason, n in self.refused.items()]
            return f"{where}: {self.frames} frames, none valid ({', '.join(why)})"
        return ""


@dataclass
class ClockReport:
    stamps: bool  # the interface gives timestamps at all (not all 0)
    points: int = 0  # clock points (per-bucket minima) the fit used
    span_s: float = 0.0  # host time between the first and the last point
    offset_s: float | None = None  # bus stamp minus host wall clock, window start, envelope
    drift_ppm: float | None = None  # + : the stamps run fast against the host
    spread_ms: float | None = None  # largest minimum delay above the envelope
    batched: int = 0  # frames sharing the stamp of the frame before
    largest_batch: int = 0  # most frames on one stamp
    backwards: int = 0  # stamps before the one before


@dataclass
class InterfaceReport:
    interface: str
    channel: str
    state: str | None = None  # python-can's bus.state, where the interface reports it
    ip_link: dict[str, Any] | None = None  # SocketCAN: parse_ip_link of `ip -details -statistics link show`
    note: str = ""  # why something is not reported


@dataclass
class ProbeReport:
    bus: str
    duration_s: float
    frames: int
    layout: str
    role: str
    required: list[str]
    ids: list[IdReport]
    messages: dict[str, MessageReport]
    clock: ClockReport
    interface: InterfaceReport
    error_frames: dict[str, int]
    last_error_frame: str = ""
    receive_errors: int = 0  # recv calls that failed (interface down)

    @property
    def missing(self) -> list[MessageReport]:
        """The required messages not present (missing, or only invalid frames)."""
        return [m for m in self.messages.values() if m.required and m.status != "present"]

    @property
    def ok(self) -> bool:
        return not self.missing

    def to_json(self) -> dict[str, Any]:
        """One JSON-able object (keys as documented in docs/buses.md)."""
        out = asdict(self)
        out["ok"] = self.ok
        out["missing"] = [m.value for m in self.missing]
        out["problems"] = [m.problem(self.duration_s) for m in self.missing]
        return out


# --------------------------------------------------------------------------- the clock fit


def lower_envelope(points: list[tuple[float, float]], segments: int = SEGMENTS) -> tuple[float, float] | None:
    """(a, b) of the line d = a + b t along the bottom of the points (t, d): the window cut
    into ``segments`` equal parts, the smallest d of each (the frame that waited least), and
    the Theil-Sen line through those minima (the median of their pairwise slopes): one vertex
    of a convex hull would carry its own jitter into the slope, and a stretch where every
    frame waited (a stalled reader, a backlog) would pull a least-squares line up; the
    medians ignore up to a quarter of such minima. None for < 2 minima."""
    if len(points) < 2:
        return None
    first = min(t for t, _ in points)
    width = (max(t for t, _ in points) - first) / segments
    if width <= 0:
        return None
    lows: dict[int, tuple[float, float]] = {}
    for t, d in points:
        key = min(int((t - first) / width), segments - 1)
        if key not in lows or d < lows[key][1]:
            lows[key] = (t, d)
    pts = sorted(lows.values())
    slopes = sorted(
        (d2 - d1) / (t2 - t1) for i, (t1, d1) in enumerate(pts) for t2, d2 in pts[i + 1 :] if t2 > t1
    )
    if not slopes:
        return None
    b = statistics.median(slopes)
    return statistics.median(d - b * t for t, d in pts), b


# --------------------------------------------------------------------------- SocketCAN's view


_NUMBER = re.compile(r"^-?\d+(\.\d+)?$")


def _number(text: str) -> int | float:
    return float(text) if "." in text else int(text)


def parse_ip_link(text: str) -> dict[str, Any]:
    """What ``ip -details -statistics link show DEV`` says about a CAN interface.

    Keys (each only when the text has it): ``link_state`` (UP, DOWN, UNKNOWN), ``flags``,
    ``qlen`` (the transmit queue), ``can_state`` (ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE,
    BUS-OFF, STOPPED), ``berr_tx``/``berr_rx`` (the controller's error counters),
    ``restart_ms``, ``bitrate``, ``sample_point``, ``listen_only`` (the ctrlmode), ``can_stats``
    (re-started, bus-errors, arbit-lost, error-warn, error-pass, bus-off), ``rx`` and ``tx``
    (bytes, packets, errors, dropped, overrun or missed, ...). vcan has only the link and
    rx/tx parts. Works with iproute2's older and newer column layouts.
    """
    out: dict[str, Any] = {}
    lines = text.splitlines()
    if lines:
        head = lines[0]
        if m := re.search(r"<([^>]*)>", head):
            out["flags"] = m.group(1).split(",")
        if m := re.search(r"\bstate (\S+)", head):
            out["link_state"] = m.group(1)
        if m := re.search(r"\bqlen (\d+)", head):
            out["qlen"] = int(m.group(1))
    for i, line in enumerate(lines):
        words = line.split()
        if m := re.search(r"can (?:<([^>]*)> )?state (\S+)(?: \(berr-counter tx (\d+) rx (\d+)\))?", line):
            if m.group(1) is not None:
                out["ctrlmode"] = m.group(1).split(",")
                out["listen_only"] = "LISTEN-ONLY" in out["ctrlmode"]
            out["can_state"] = m.group(2)
            if m.group(3) is not None:
                out["berr_tx"], out["berr_rx"] = int(m.group(3)), int(m.group(4))
            if r := re.search(r"restart-ms (\d+)", line):
                out["restart_ms"] = int(r.group(1))
        if words[:1] == ["bitrate"] and len(words) > 1 and words[1].isdigit():
            out["bitrate"] = int(words[1])
            if "sample-point" in words:
                out["sample_point"] = _number(words[words.index("sample-point") + 1])
        # A header line, then its numbers (the CAN counters' line may go on with other details).
        nxt = list(itertools.takewhile(_NUMBER.match, lines[i + 1].split())) if i + 1 < len(lines) else []
        if words[:1] in (["RX:"], ["TX:"]) and len(nxt) >= len(words) - 1:
            out[words[0][:2].lower()] = dict(zip(words[1:], map(_number, nxt)))
        elif "bus-errors" in words and len(nxt) >= len(words):
            out["can_stats"] = dict(zip(words, map(_number, nxt)))
    return out


def ip_link(channel: str, run: Callable[..., Any] = subprocess.run) -> tuple[dict[str, Any] | None, str]:
    """``parse_ip_link`` of the live interface; (None, why) when ``ip`` cannot tell."""
    ip = shutil.which("ip")
    if ip is None:
        return None, "no ip command (iproute2) to read the interface's counters"
    try:
        done = run(
            [ip, "-details", "-statistics", "link", "show", "dev", channel],
            capture_output=True,
            text=True,
            timeout=IP_TIMEOUT,
            check=False,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"ip link show {channel}: {exc}"
    if done.returncode != 0:
        return None, f"ip link show {channel}: {' '.join(done.stderr.split()) or f'exit {done.returncode}'}"
    return parse_ip_link(done.stdout), ""


def interface_report(bus: can.BusABC, interface: str, channel: Any) -> InterfaceReport:
    """python-can's state where the interface has one; SocketCAN's counters from ``ip``."""
    rep = InterfaceReport(interface, str(channel))
    notes = []
    if type(bus).state is not can.BusABC.state:
        try:
            rep.state = getattr(bus.state, "name", str(bus.state))
        except Exception as exc:  # whatever a driver raises: the report goes on without it
            notes.append(f"bus.state: {type(exc).__name__}: {exc}")
    else:
        notes.append(f"python-can's {interface} interface reports no bus state")
    if interface == "socketcan":
        rep.ip_link, why = ip_link(str(channel))
        if why:
            notes.append(why)
    rep.note = "; ".join(notes)
    return rep


# --------------------------------------------------------------------------- listening


class _IdCount:
    __slots__ = ("dlc", "first", "first_stamp", "frames", "last", "last_stamp", "remote")

    def __init__(self, read: float, stamp: float) -> None:
        self.frames = 0
        self.remote = 0
        self.first = self.last = read
        self.first_stamp = self.last_stamp = stamp
        self.dlc: collections.Counter[int] = collections.Counter()

    def rate(self, stamps: bool, drift_ppm: float | None) -> float | None:
        """Frames/s from the first to the last frame: over their bus stamps when those are
        usable (taken where the frame arrived, free of this process's scheduling), scaled to
        host seconds by the drift; else over the read times."""
        if self.frames < 2:
            return None
        span = self.last_stamp - self.first_stamp
        if stamps and span > 0:
            span /= 1.0 + (drift_ppm or 0.0) * 1e-6
        else:
            span = self.last - self.first
        return (self.frames - 1) / span if span > 0 else None


class _KindCheck:
    """One layout message's frames: CRC, value checks, alive counter steps."""

    def __init__(self, layout: Any, kind: str) -> None:
        self.layout = layout
        self.kind = kind
        self.message = layout.messages[kind]
        self.crc = layout.crc_of(kind)
        self.alive_name = layout.alive_name
        self.frames = self.valid = self.crc_ok = self.crc_bad = self.wrong_length = 0
        self.refused: collections.Counter[str] = collections.Counter()
        self.counter = CounterReport()
        self._last_alive: int | None = None

    def frame(self, data: bytes) -> None:
        self.frames += 1
        msg = self.message
        if len(data) != msg.length:
            self.wrong_length += 1
            return
        if self.crc is not None:
            if self.crc.read(data) != self.crc.compute(msg.frame_id, data):
                self.crc_bad += 1
                return
            self.crc_ok += 1
        try:
            raw = msg.decode(data, decode_choices=False, scaling=False)
        except Exception:  # cantools refuses what it cannot unpack: a layout mismatch
            self.refused["undecodable"] += 1
            return
        if self.alive_name is not None:
            alive = int(raw[self.alive_name])
            if self._last_alive is not None:
                delta = (alive - self._last_alive) % _COUNTER_MODULO
                if delta == 1:
                    self.counter.in_sequence += 1
                elif delta == 0:
                    self.counter.repeated += 1
                else:
                    self.counter.jumps += 1
            self._last_alive = alive
        try:
            self.layout.unpack(self.kind, raw)
        except _RejectError as exc:
            self.refused[exc.reason] += 1
            return
        self.valid += 1


class Analyser:
    """Takes frames as they are read (``frame``) and gives the ``ProbeReport`` (``report``)."""

    def __init__(
        self,
        layout_source: LayoutSource = DEFAULT_DBC,
        ids: FrameIds | None = None,
        required: Iterable[str] | None = None,
        start: float = 0.0,
        wall_at_start: float | None = None,
    ) -> None:
        self.layout = frame_layout(layout_source)
        self.ids = ids or self.layout.ids
        self.layout_name = describe_layout(layout_source)
        carried = [k for k in KINDS if k in self.layout.messages and k in self.ids.by_kind()]
        self.required = list(carried if required is None else (k for k in required if k in carried))
        self.kind_of = {(self.ids.by_kind()[k], self.ids.is_extended(k)): k for k in carried}
        self.checks = {k: _KindCheck(self.layout, k) for k in carried}
        self.start = start
        self.wall0 = time.time() if wall_at_start is None else wall_at_start
        self.frames = 0
        self.id_counts: dict[tuple[int, bool], _IdCount] = {}
        self.error_frames = dict.fromkeys(("bus_off", "error_passive", "restarted", "error_frame"), 0)
        self.last_error_frame = ""
        self.receive_errors = 0
        self._buckets: dict[int, tuple[float, float]] = {}  # bucket -> (t, smallest delay)
        self._stamped = 0
        self._prev_stamp: float | None = None
        self._batch = 1
        self._largest_batch = 0
        self._batched = 0
        self._backwards = 0

    def frame(self, msg: can.Message, read: float) -> None:
        """One frame read at monotonic ``read``."""
        self._clock(msg.timestamp, read)
        if msg.is_error_frame:
            kind, text = decode_error_frame(msg)
            self.error_frames[kind] += 1
            self.last_error_frame = text
            return
        self.frames += 1
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        count = self.id_counts.get(key)
        if count is None:
            count = self.id_counts[key] = _IdCount(read, msg.timestamp)
        count.frames += 1
        count.last = read
        count.last_stamp = msg.timestamp
        count.dlc[msg.dlc] += 1
        if msg.is_remote_frame:
            count.remote += 1
            return
        kind = self.kind_of.get(key)
        if kind is not None:
            self.checks[kind].frame(bytes(msg.data))

    def _clock(self, stamp: float, read: float) -> None:
        if not stamp or not math.isfinite(stamp):
            return
        self._stamped += 1
        prev = self._prev_stamp
        if prev is not None:
            if stamp == prev:
                self._batched += 1
                self._batch += 1
            else:
                self._batch = 1
                if stamp < prev:
                    self._backwards += 1
        self._largest_batch = max(self._largest_batch, self._batch)
        self._prev_stamp = stamp
        t = read - self.start
        delay = self.wall0 + t - stamp  # host wall clock at the read minus the stamp
        key = int(t // BUCKET)
        best = self._buckets.get(key)
        if best is None or delay < best[1]:
            self._buckets[key] = (t, delay)

    def clock_report(self) -> ClockReport:
        rep = ClockReport(stamps=self._stamped > 0, batched=self._batched, backwards=self._backwards)
        rep.largest_batch = self._largest_batch
        points = list(self._buckets.values())
        rep.points = len(points)
        if not points:
            return rep
        ts = [t for t, _ in points]
        rep.span_s = max(ts) - min(ts)
        fit = lower_envelope(points) if rep.span_s >= 0.5 else None
        if fit is None:  # too short for a slope: the offset alone, at the smallest delay
            a, b = min(d for _, d in points), 0.0
        else:
            a, b = fit
            rep.drift_ppm = -b * 1e6
        rep.offset_s = -a
        rep.spread_ms = max(d - (a + b * t) for t, d in points) * 1e3
        return rep

    def report(self, duration: float, bus: str, role: str, interface: InterfaceReport) -> ProbeReport:
        clock = self.clock_report()
        # Stamps a rate can use: every frame has one, none went backwards, no step in the window.
        stamps = (
            self._stamped == self.frames + sum(self.error_frames.values())
            and not clock.backwards
            and clock.spread_ms is not None
            and clock.spread_ms < STAMPS_SPREAD_MS
        )
        ids = []
        for (can_id, ext), c in sorted(self.id_counts.items()):
            rate = c.rate(stamps, clock.drift_ppm)
            ids.append(
                IdReport(
                    can_id, ext, c.frames, rate, sorted(c.dlc), self.kind_of.get((can_id, ext)), c.remote
                )
            )
        rates = {(r.id, r.extended): r.rate_hz for r in ids}
        messages = {}
        for kind, chk in self.checks.items():
            can_id, ext = self.ids.by_kind()[kind], self.ids.is_extended(kind)
            status = "present" if chk.valid else ("invalid" if chk.frames else "missing")
            messages[kind] = MessageReport(
                kind,
                VALUE_NAMES[kind],
                chk.message.name,
                can_id,
                ext,
                status,
                frames=chk.frames,
                valid=chk.valid,
                rate_hz=rates.get((can_id, ext)),
                e2e=chk.crc is not None and chk.alive_name is not None,
                crc_ok=chk.crc_ok,
                crc_bad=chk.crc_bad,
                wrong_length=chk.wrong_length,
                refused=dict(chk.refused),
                counter=chk.counter,
                required=kind in self.required,
            )
        return ProbeReport(
            bus=bus,
            duration_s=duration,
            frames=self.frames,
            layout=self.layout_name,
            role=role,
            required=[VALUE_NAMES[k] for k in self.required],
            ids=ids,
            messages=messages,
            clock=clock,
            interface=interface,
            error_frames=dict(self.error_frames),
            last_error_frame=self.last_error_frame,
            receive_errors=self.receive_errors,
        )


def required_kinds(role: str) -> tuple[str, ...] | None:
    """The kinds a probe for ``role`` requires; None (both): every kind the layout carries."""
    if role not in (*ROLE_NEEDS, "both"):
        raise ValueError(f"role {role!r}: expected controller, plant or both")
    return ROLE_NEEDS.get(role)


def listen(
    bus: can.BusABC,
    duration: float,
    analyser: Analyser,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Read every frame for ``duration`` s into ``analyser``; never sends anything.

    An interface that goes down (``can.CanOperationError``) is counted and waited out; any
    other python-can error ends the probe (``BusError``).
    """
    end = analyser.start + duration
    while (remaining := end - clock()) > 0:
        try:
            msg = bus.recv(min(remaining, RECV_SLICE))
        except can.CanOperationError:
            analyser.receive_errors += 1
            time.sleep(min(max(end - clock(), 0.0), RECV_SLICE))
            continue
        except can.CanError as exc:
            raise BusError(f"bus error while receiving: {exc}") from None
        if msg is not None:
            analyser.frame(msg, clock())


def probe(
    bus: can.BusABC,
    duration: float,
    *,
    layout: LayoutSource = DEFAULT_DBC,
    ids: FrameIds | None = None,
    role: str = "both",
    name: str = "",
    interface: str = "",
    channel: Any = None,
    clock: Callable[[], float] = time.monotonic,
) -> ProbeReport:
    """Listen on ``bus`` (already open; no filters are set, nothing is sent) and report."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration {duration!r}: expected > 0 s")
    bus.set_filters(None)  # every frame (a node's kernel filters are not ours)
    analyser = Analyser(layout, ids, required_kinds(role), start=clock())
    listen(bus, duration, analyser, clock)
    iface = interface_report(
        bus, interface or type(bus).__name__, channel if channel is not None else bus.channel_info
    )
    return analyser.report(duration, name or str(bus.channel_info), role, iface)


def describe_layout(source: LayoutSource) -> str:
    """The layout's name for a report: the DBC file, or the user DBC of a ``[hil.dbc]`` mapping."""
    file = getattr(source, "file", None)
    return f"{file} ([hil.dbc])" if file is not None else str(source)


__all__ = [
    "Analyser",
    "ClockReport",
    "IdReport",
    "InterfaceReport",
    "MessageReport",
    "ProbeReport",
    "interface_report",
    "ip_link",
    "listen",
    "lower_envelope",
    "parse_ip_link",
    "probe",
    "required_kinds",
]
