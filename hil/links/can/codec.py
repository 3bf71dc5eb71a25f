"""CAN frame contract of the HIL bridge: E2E-protected encoding and checked decoding.

The signal layout lives only in a DBC file, one per E2E profile (``hil.links.can.profiles``:
``configs/hil.dbc`` for ``crc8``, the default, ``configs/hil_crc16.dbc`` for ``crc16``);
every signal's bits are read from that file by cantools, and compiled once to shifts and
masks (``hil.links.can.compiled``: the same bits as cantools' own encode and decode, checked
by ``tests/test_compiled_codec.py``; ``compiled=False`` packs through cantools). A user DBC
is packed by cantools. This module adds what a DBC cannot express:

* **E2E protection** in the manner of AUTOSAR E2E profiles 1 and 5. The ``CRC`` signal
  (byte aligned, Intel order) holds a CRC over the 2-byte data id (CAN id low byte, then
  high byte) followed by every other payload byte, filled in after cantools has packed the
  rest. The width of the signal in the DBC selects the CRC: 8 bits CRC-8 SAE J1850
  (profile 1's; byte 0, covering bytes 1..7), 16 bits CRC-16/CCITT-FALSE (profile 5's;
  bytes 0-1, covering bytes 2..7). ``Alive`` is a 4-bit counter per frame kind,
  incremented mod 16 on every ``Encoder.encode``; where it sits is the DBC's business.
* **Saturation, not wrap-around.** Values are rounded to the signal resolution and
  clamped to the representable range ``+-(2^(n-1)-1) * scale``; a clamped value sets
  ``Flags`` bit0 (``ControllerStatus`` has no ``Flags`` field: its saturation is only
  reported in ``EncodedFrame.saturated``). Counters wrap on purpose (``Cycle`` mod 2^16,
  ``Step`` mod 2^24); ``Overruns`` sticks at its largest raw value (65535, or 4095).
* **Not-a-number marker.** The most negative raw value of each signed value signal
  (-2^(n-1): -2^23, -2^19, -2^15, -2^13) is reserved: NaN and +-inf are sent as that marker and
  the decoder rejects the frame as ``"non_finite"``.
* **Receiver checks** (``Decoder.decode``), in this order: unknown id (an extended id
  only where the layout has one),
  wrong length, bad CRC, non-finite value, mode outside the DBC value table, value
  outside its plausible limits, then the alive counter (``hil.links.checks.e2e``: repeated, wrong
  sequence, not yet synchronised), then the change since the last accepted value
  (``hil.links.checks.plausibility``: rates per second over the samples between). Counters skipped within the window are counted as lost.

A user DBC (a scenario's ``[hil.dbc]``, ``hil.links.can.dbcmap``) is another layout for the same
``Encoder`` and ``Decoder``: its own ids, signals and ranges, E2E in its own signals or none.

A re-send is sending the same ``EncodedFrame`` again (no new counter). The receiver
rejects the copy as ``"stale"`` (AUTOSAR's REPEATED) once the original has been
accepted; that is the point of the counter. A fresh ``encode`` is needed to deliver new
information.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

import can

from hil.links.can.compiled import compiled_layout
from hil.links.can.layout import (
    _CYCLE_MASK,
    _FLAG_SATURATED,
    REJECT_REASONS,
    FrameIds,
    FrameLayout,
    _load_layout,
    _RejectError,
)
from hil.links.can.profiles import DEFAULT_PROFILE, PROFILES
from hil.links.checks import e2e
from hil.links.checks.plausibility import PlausibilitySettings, limits_violation, step_violation
from hil.values import KINDS, MODES, ActuatorCommand, ControllerStatus, FaultTruth, FrameValue, PlantState

__all__ = [
    "CRC16_DBC",
    "DEFAULT_DBC",
    "FAULT_ESTIMATE_RANGE",
    "FAULT_ESTIMATE_RESOLUTION",
    "S_RANGE",
    "S_RESOLUTION",
    "U_RANGE",
    "U_RESOLUTION",
    "X_RANGE",
    "X_RESOLUTION",
    "DecodeResult",
    "Decoder",
    "EncodedFrame",
    "Encoder",
    "LayoutSource",
    "e2e_crc",
    "frame_layout",
]

DEFAULT_DBC: Final[Path] = PROFILES[DEFAULT_PROFILE]
CRC16_DBC: Final[Path] = PROFILES["crc16"]


def e2e_crc(data_id: int, data: bytes, dbc_path: Path | str = DEFAULT_DBC) -> int:
    """E2E CRC of a frame in the layout of ``dbc_path``: over the data id (low byte, high
    byte), then the payload bytes not holding the CRC (``data[1:8]`` for the default layout).
    """
    return frame_layout(dbc_path).crc.compute(data_id, data)


LayoutSource = Path | str | Any
"""What ``frame_layout`` reads: a built-in profile's DBC file (``PROFILES[name]``) or a
user DBC's mapping (``hil.links.can.dbcmap.DbcMapping``, a scenario's ``[hil.dbc]`` table)."""


def frame_layout(dbc_path: LayoutSource = DEFAULT_DBC) -> Any:
    """The layout of a DBC file or of a user mapping (read once).

    ``frame_layout(PROFILES["crc16"]).x1.limit``; ``frame_layout(mapping)`` is a
    ``hil.links.can.dbcmap.UserLayout``. Both serve ``Encoder`` and ``Decoder`` alike.
    """
    if isinstance(dbc_path, (str, Path)):
        return _load_layout(Path(dbc_path).resolve())
    from hil.links.can.dbcmap import user_layout  # a user layout needs the scenario's mapping module

    return user_layout(dbc_path)


_DEFAULT: Final = frame_layout(DEFAULT_DBC)

# The default profile's figures; another profile's are in its ``frame_layout``.
X_RANGE: Final[float] = _DEFAULT.x1.limit
"""Largest |x1|, |x2| (and |f|) representable: (2^23 - 1) * 1e-5."""
X_RESOLUTION: Final[float] = _DEFAULT.x1.scale
U_RANGE: Final[float] = _DEFAULT.u.limit
"""Largest |u| representable: (2^23 - 1) * 1e-4."""
U_RESOLUTION: Final[float] = _DEFAULT.u.scale
FAULT_ESTIMATE_RANGE: Final[float] = _DEFAULT.fault_estimate.limit
FAULT_ESTIMATE_RESOLUTION: Final[float] = _DEFAULT.fault_estimate.scale
S_RANGE: Final[float] = _DEFAULT.s.limit
S_RESOLUTION: Final[float] = _DEFAULT.s.scale
if tuple(_DEFAULT.mode_raw) != MODES:  # the built-in DBC's Mode value table numbers hil.values.MODES
    raise ImportError(f"{DEFAULT_DBC}: the Mode value table must be {', '.join(MODES)} in this order")




# --------------------------------------------------------------------------- encoder


@dataclass(frozen=True)
class EncodedFrame:
    """One encoded frame. Sending it twice is a re-send (same counter, rejected as stale)."""

    arbitration_id: int
    data: bytes
    saturated: bool
    alive: int
    kind: str
    extended: bool = False  # a 29-bit id

    def to_message(self, timestamp: float = 0.0) -> can.Message:
        """The frame as a python-can classic-CAN message."""
        return can.Message(
            timestamp=timestamp,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.extended,
            dlc=len(self.data),
            data=self.data,
        )


_KIND_OF: Final = {
    PlantState: "plant_state",
    ActuatorCommand: "actuator_command",
    FaultTruth: "fault_truth",
    ControllerStatus: "controller_status",
}


class Encoder:
    """Encodes value dataclasses into frames; one alive counter per kind.

    ``dbc_path`` is the layout: ``PROFILES[name]`` (default crc8's) or a user DBC's
    ``hil.links.can.dbcmap.DbcMapping``. A layout without CRC and alive signals (a user DBC with
    ``e2e = "none"``) gets neither; ``EncodedFrame.alive`` still counts.
    """

    def __init__(
        self, ids: FrameIds | None = None, dbc_path: LayoutSource = DEFAULT_DBC, compiled: bool = True
    ) -> None:
        self._layout = frame_layout(dbc_path)
        self.ids = ids = ids or self._layout.ids
        self._id = ids.by_kind()
        self._alive = dict.fromkeys(KINDS, 0)
        # A built-in layout packs through its compiled form (hil.links.can.compiled); a user
        # DBC's, or compiled=False (the A/B of tests/test_compiled_codec.py), through cantools.
        fast = compiled_layout(self._layout) if compiled and isinstance(self._layout, FrameLayout) else None
        self._fast = None if fast is None else {
            kind: (fast.encode[kind], self._layout.crc_of(kind), self._layout.messages[kind].frame_id,
                   self._id[kind], self.ids.is_extended(kind))
            for kind in fast.encode if kind in self._id
        }  # fmt: skip

    def carries(self, kind: str) -> bool:
        """Whether the layout has a frame for ``kind``."""
        return kind in self._layout.messages and kind in self._id

    def encode(self, value: FrameValue) -> EncodedFrame | None:
        """Encode ``value``; advances that kind's alive counter. Raises TypeError for other types.

        None when the layout has no frame for that kind: a user DBC may leave out FaultTruth
        and ControllerStatus, and a node must not need to know.
        """
        try:
            kind = _KIND_OF[type(value)]
        except KeyError:
            raise TypeError(f"cannot encode {type(value).__name__}") from None
        fast = self._fast
        if fast is not None:
            try:
                pack, crc, data_id, can_id, extended = fast[kind]
            except KeyError:
                return None
            alive = self._alive[kind]
            payload, saturated = pack(value, alive)
            self._alive[kind] = (alive + 1) & 0xF
            return EncodedFrame(can_id, crc.stamp(data_id, payload), saturated, alive, kind, extended)
        if not self.carries(kind):
            return None
        layout = self._layout
        signals, saturated = layout.pack(kind, value)
        alive = self._alive[kind]
        self._alive[kind] = (alive + 1) & 0xF
        crc = layout.crc_of(kind)
        if crc is not None:
            signals[layout.crc_name] = 0
        if layout.alive_name is not None:
            signals[layout.alive_name] = alive
        message = layout.messages[kind]
        payload = message.encode(signals, scaling=False, strict=False)
        data = crc.stamp(message.frame_id, payload) if crc is not None else payload
        return EncodedFrame(self._id[kind], data, saturated, alive, kind, self.ids.is_extended(kind))


# --------------------------------------------------------------------------- decoder


def fast_alive(layout: Any, kind: str, data: bytes) -> int:
    """The alive counter of a refused frame of a compiled layout (a built-in one always has it)."""
    return compiled_layout(layout).messages[kind].fields[layout.alive_name].get(int.from_bytes(data, "little"))


@dataclass(frozen=True)
class DecodeResult:
    """Outcome of one ``Decoder.decode``; ``value`` is None unless the frame was accepted."""

    kind: str | None
    value: FrameValue | None = None
    alive: int | None = None
    flags: int = 0
    saturated: bool = False
    lost: int = 0
    reject: str | None = None
    status: str = ""  # the counter verdict of an accepted frame (hil.links.checks.e2e: OK, OKSOMELOST, ADOPTED)
    detail: str | None = None  # an implausible frame's signal, value, change and limit

    @property
    def ok(self) -> bool:
        """True when the frame was accepted."""
        return self.reject is None


class Decoder:
    """Checks and decodes received frames, keeping per-kind counter state and counts.

    ``sequence`` gives the alive-counter rules (``hil.links.checks.e2e.SequenceSettings``), one for all
    kinds or one per kind; the default accepts exactly the next counter and the first frame
    at once, as a single in-order stream needs. ``dbc_path`` is the layout, as for ``Encoder``. ``plausibility`` adds the limits and
    rate-of-change checks (none by default; a refused frame's ``detail`` says signal, value,
    change and limit). ``stats`` counts ``accepted``, each reason
    of ``REJECT_REASONS`` and ``lost`` (counters skipped within the window).

    A layout without alive counters (``e2e = "none"``) has no CRC, counter or repeat check:
    every frame is new (status ``OK``, nothing lost as far as anyone can tell), and
    ``DecodeResult.alive`` is this receiver's count of that kind's frames mod 16, so that a
    refused frame still breaks the run of consecutive counters a controller watches.
    """

    def __init__(
        self,
        ids: FrameIds | None = None,
        dbc_path: LayoutSource = DEFAULT_DBC,
        sequence: e2e.SequenceSettings | Mapping[str, e2e.SequenceSettings] | None = None,
        plausibility: PlausibilitySettings | None = None,
        compiled: bool = True,
    ) -> None:
        self._layout = frame_layout(dbc_path)
        built_in = compiled and isinstance(self._layout, FrameLayout)  # as for Encoder
        fast = compiled_layout(self._layout) if built_in else None
        self._fast = None if fast is None else {
            kind: (unpack, self._layout.messages[kind].length, self._layout.crc_of(kind),
                   self._layout.messages[kind].frame_id)
            for kind, unpack in fast.decode.items()
        }  # fmt: skip
        self.ids = ids = ids or self._layout.ids
        self._kind_by_id = {
            (can_id, ids.is_extended(kind)): kind
            for kind, can_id in ids.by_kind().items()
            if kind in self._layout.messages
        }
        in_order = e2e.SequenceSettings(sync_frames=1)
        if sequence is None or isinstance(sequence, e2e.SequenceSettings):
            per_kind = dict.fromkeys(KINDS, sequence or in_order)
        else:
            per_kind = {kind: sequence.get(kind, in_order) for kind in KINDS}
        self._seq = {kind: e2e.SequenceCheck(rules) for kind, rules in per_kind.items()}
        self._arrivals = dict.fromkeys(KINDS, 0)  # the counter of a layout without one
        self.plausibility = plausibility
        self._last: dict[str, FrameValue | None] = dict.fromkeys(KINDS)
        self._expect: dict[str, Callable[[Any], bool]] = {}
        self.stats: dict[str, int] = dict.fromkeys(("accepted", *REJECT_REASONS, "lost"), 0)

    def expect(self, kind: str, check: Callable[[Any], bool] | None) -> None:
        """Take only values of ``kind`` for which ``check`` holds (None: all again); the others
        are refused as ``unexpected`` before the counter check, so they neither move the
        reference nor build a candidate sequence. A lockstep plant waits for the one command
        that answers its state: a forged frame must also guess that to count at all."""
        if check is None:
            self._expect.pop(kind, None)
        else:
            self._expect[kind] = check

    @property
    def rejected_total(self) -> int:
        """Number of frames rejected for any reason."""
        return sum(self.stats[reason] for reason in REJECT_REASONS)

    def reset_counter(self, kind: str) -> None:
        """Forget the counter state of ``kind`` (e.g. after a known peer restart)."""
        if kind not in self._seq:
            raise ValueError(f"unknown frame kind {kind!r}; expected one of {', '.join(KINDS)}")
        self._seq[kind].reset()

    def decode_message(self, msg: can.Message, now: float | None = None) -> DecodeResult:
        """``decode`` for a python-can message."""
        return self.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, now)

    def decode(
        self, arbitration_id: int, data: bytes, is_extended_id: bool = False, now: float | None = None
    ) -> DecodeResult:
        """Check and decode one frame arriving at ``now`` (monotonic s; see the module docstring)."""
        kind = self._kind_by_id.get((arbitration_id, bool(is_extended_id)))
        if kind is None:
            return self._reject(None, "unknown_id")
        layout = self._layout
        counted = layout.alive_name is not None
        arrival = self._arrivals[kind]
        self._arrivals[kind] = (arrival + 1) & 0xF
        fast = self._fast
        if fast is not None:  # a built-in layout, compiled: the same checks in the same order
            unpack, length, crc, data_id = fast[kind]
            if len(data) != length:
                return self._reject(kind, "wrong_length")
            if type(data) is not bytes:
                data = bytes(data)
            if crc.read(data) != crc.compute(data_id, data):
                return self._reject(kind, "bad_crc")
            try:
                value, flags, alive = unpack(data)
            except _RejectError as exc:
                return self._reject(kind, exc.reason, fast_alive(layout, kind, data))
        else:
            message = layout.messages[kind]
            if len(data) != message.length:
                return self._reject(kind, "wrong_length")
            data = bytes(data)
            crc = layout.crc_of(kind)
            if crc is not None and crc.read(data) != crc.compute(message.frame_id, data):
                return self._reject(kind, "bad_crc")
            raw = message.decode(data, decode_choices=False, scaling=False)
            alive = int(raw[layout.alive_name]) if counted else arrival
            try:
                value, flags = layout.unpack(kind, raw)
            except _RejectError as exc:
                return self._reject(kind, exc.reason, alive)
        plaus = self.plausibility
        if plaus is not None and (bad := limits_violation(plaus, kind, value)) is not None:
            return self._reject(kind, "implausible", alive, bad)
        check = self._expect.get(kind)
        if check is not None and not check(value):
            return self._reject(kind, "unexpected", alive)
        seq = self._seq[kind]
        verdict = seq.check(alive, data, now) if counted else e2e.Verdict(e2e.OK)
        status = verdict.status
        if status not in e2e.ACCEPTING:
            reason = {e2e.REPEATED: "stale", e2e.WRONGSEQUENCE: "wrong_sequence"}.get(status, "sync")
            return self._reject(kind, reason, alive)
        prev = self._last[kind]
        if layout.derived_cycle and kind == "actuator_command" and prev is not None:
            # No Cycle signal: the command's cycle is the count of commands sent, as the counter says.
            value = replace(value, cycle=(prev.cycle + verdict.lost + 1) & _CYCLE_MASK)  # type: ignore[union-attr, type-var]
        if (
            plaus is not None
            and status != e2e.ADOPTED
            and prev is not None
            and (bad := step_violation(plaus, kind, value, prev, verdict.lost + 1)) is not None
        ):
            return self._reject(kind, "implausible", alive, bad)
        if counted:
            seq.accept(alive, data, now)
        self._last[kind] = value
        self.stats["accepted"] += 1
        self.stats["lost"] += verdict.lost
        return DecodeResult(
            kind, value, alive, flags, bool(flags & _FLAG_SATURATED), verdict.lost, status=status
        )

    def _reject(self, kind: str | None, reason: str, alive: int | None = None, why: Any = None) -> DecodeResult:
        self.stats[reason] += 1
        return DecodeResult(kind, alive=alive, reject=reason, detail=None if why is None else str(why))
