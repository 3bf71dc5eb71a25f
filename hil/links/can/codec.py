"""CAN frame contract of the HIL bridge: E2E-protected encoding and checked decoding.

The signal layout lives only in a DBC file, one per E2E profile (``hil.links.can.profiles``:
``configs/hil.dbc`` for ``crc8``, the default, ``configs/hil_crc16.dbc`` for ``crc16``);
every signal is packed and unpacked by cantools from that file. This module adds what a
DBC cannot express:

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
  (``hil.links.checks.plausibility``). Counters skipped within the window are counted as lost.

A user DBC (a scenario's ``[hil.dbc]``, ``hil.links.can.dbcmap``) is another layout for the same
``Encoder`` and ``Decoder``: its own ids, signals and ranges, E2E in its own signals or none.

A re-send is sending the same ``EncodedFrame`` again (no new counter). The receiver
rejects the copy as ``"stale"`` (AUTOSAR's REPEATED) once the original has been
accepted; that is the point of the counter. A fresh ``encode`` is needed to deliver new
information.
"""

from __future__ import annotations

import binascii
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Final

import can
import cantools
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from hil.links.can.profiles import DEFAULT_PROFILE, PROFILES
from hil.links.checks import e2e
from hil.links.checks.plausibility import PlausibilitySettings, plausible_step, within_limits

__all__ = [
    "CRC16_DBC",
    "CRC_ALGORITHMS",
    "DEFAULT_DBC",
    "FAULT_ESTIMATE_RANGE",
    "FAULT_ESTIMATE_RESOLUTION",
    "KINDS",
    "MODES",
    "PROFILES",
    "REJECT_REASONS",
    "S_RANGE",
    "S_RESOLUTION",
    "U_RANGE",
    "U_RESOLUTION",
    "X_RANGE",
    "X_RESOLUTION",
    "ActuatorCommand",
    "ControllerStatus",
    "CrcAlgorithm",
    "CrcField",
    "DecodeResult",
    "Decoder",
    "EncodedFrame",
    "Encoder",
    "FaultTruth",
    "FrameIds",
    "FrameLayout",
    "LayoutSource",
    "PlantState",
    "ValueSignal",
    "crc8_j1850",
    "crc16_ccitt_false",
    "e2e_crc",
    "frame_layout",
]

DEFAULT_DBC: Final[Path] = PROFILES[DEFAULT_PROFILE]
CRC16_DBC: Final[Path] = PROFILES["crc16"]

KINDS: Final = ("plant_state", "actuator_command", "fault_truth", "controller_status")
"""Frame kinds; also the field names of ``FrameIds`` and the keys of ``DecodeResult.kind``."""

_MESSAGE_NAMES: Final = {
    "plant_state": "PlantState",
    "actuator_command": "ActuatorCommand",
    "fault_truth": "FaultTruth",
    "controller_status": "ControllerStatus",
}

REJECT_REASONS: Final = (
    "unknown_id",
    "wrong_length",
    "bad_crc",
    "non_finite",
    "invalid_value",
    "implausible",
    "unexpected",
    "stale",
    "wrong_sequence",
    "sync",
)
"""Values of ``DecodeResult.reject``, in the order the decoder checks them (``implausible``
also comes after the counter check, for the change since the last accepted value;
``unexpected``: a value the receiver said it does not wait for, see ``Decoder.expect``)."""

_FRAME_LENGTH: Final = 8
_FLAG_SATURATED: Final = 0x1
_FLAG_SAFE: Final = 0x2


# --------------------------------------------------------------------------- CRC / E2E


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE: Final = _crc8_table(0x1D)


def _crc8_update(crc: int, data: bytes) -> int:
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8_j1850(data: bytes, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850: poly 0x1D, register start ``init``, final xor 0xFF, no reflection.

    ``crc8_j1850(b"123456789") == 0x4B``.
    """
    return _crc8_update(init, data) ^ 0xFF


def crc16_ccitt_false(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (AUTOSAR's CRC-16, E2E profile 5): poly 0x1021, register start
    ``init``, no reflection, no final xor. ``crc16_ccitt_false(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, init)  # the same CRC, in C


@dataclass(frozen=True)
class CrcAlgorithm:
    """A CRC without reflection: register start ``init``, ``update``, final xor ``xor_out``."""

    name: str
    width: int
    init: int
    xor_out: int
    update: Callable[[int, bytes], int]  # register after feeding data, before the final xor

    def __call__(self, data: bytes) -> int:
        return self.update(self.init, data) ^ self.xor_out


CRC_ALGORITHMS: Final[Mapping[int, CrcAlgorithm]] = {
    8: CrcAlgorithm("CRC-8 SAE J1850", 8, 0xFF, 0xFF, _crc8_update),
    16: CrcAlgorithm("CRC-16/CCITT-FALSE", 16, 0xFFFF, 0, lambda crc, data: binascii.crc_hqx(data, crc)),
}
"""The CRC of a layout, by the width of its ``CRC`` signal: AUTOSAR E2E profile 1's, profile 5's."""


class CrcField:
    """Where a layout's CRC sits and what it covers.

    The CRC signal's bytes hold it, low byte first (Intel order, as the DBC says); it covers
    the data id (low byte, high byte), then every other payload byte in order. The data id
    of a frame kind is its CAN id in the DBC file and stays the same when a configuration
    moves the frame to another CAN id: two peers that disagree on which id carries which
    frame then see CRC errors instead of misread values.
    """

    __slots__ = ("_after_id", "algorithm", "end", "first", "length")

    def __init__(self, signal: DbcSignal, length: int = _FRAME_LENGTH) -> None:
        algorithm = CRC_ALGORITHMS.get(signal.length)
        if (
            algorithm is None
            or signal.start % 8
            or signal.byte_order != "little_endian"
            or signal.is_signed
            or signal.start + signal.length > 8 * length
        ):
            widths = " or ".join(str(w) for w in CRC_ALGORITHMS)
            raise ValueError(f"signal CRC: expected an unsigned Intel {widths}-bit signal on whole bytes")
        self.algorithm = algorithm
        self.first = signal.start // 8
        self.end = self.first + signal.length // 8
        self.length = length  # of the frame, bytes
        self._after_id: dict[int, int] = {}  # data id -> CRC register after it (computed once)

    @property
    def covered(self) -> tuple[int, ...]:
        """Indices of the payload bytes the CRC covers (after the data id)."""
        return tuple(i for i in range(self.length) if not self.first <= i < self.end)

    def compute(self, data_id: int, data: bytes) -> int:
        """The CRC of ``data`` (the whole frame; its CRC bytes are ignored) sent with ``data_id``.

        Only the low 16 bits of the data id enter (an extended id's upper bits do not)."""
        alg = self.algorithm
        reg = self._after_id.get(data_id)
        if reg is None:
            reg = self._after_id[data_id] = alg.update(
                alg.init, bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))
            )
        rest = data[self.end :] if self.first == 0 else data[: self.first] + data[self.end :]
        return alg.update(reg, rest) ^ alg.xor_out

    def read(self, data: bytes) -> int:
        """The CRC a frame carries."""
        return int.from_bytes(data[self.first : self.end], "little")

    def stamp(self, data_id: int, data: bytes) -> bytes:
        """``data`` with its CRC bytes set to the CRC of the rest."""
        crc = self.compute(data_id, data).to_bytes(self.end - self.first, "little")
        return data[: self.first] + crc + data[self.end :]


def e2e_crc(data_id: int, data: bytes, dbc_path: Path | str = DEFAULT_DBC) -> int:
    """E2E CRC of a frame in the layout of ``dbc_path``: over the data id (low byte, high
    byte), then the payload bytes not holding the CRC (``data[1:8]`` for the default layout).
    """
    return frame_layout(dbc_path).crc.compute(data_id, data)


# --------------------------------------------------------------------------- DBC access


class _RejectError(Exception):
    """A received value the decoder refuses, with the reason (one of ``REJECT_REASONS``)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


class ValueSignal:
    """Raw <-> physical conversion of one signed value signal of a built-in profile's DBC."""

    __slots__ = (
        "_to_physical",
        "bits",
        "high",
        "limit",
        "low",
        "name",
        "nan_raw",
        "raw_max",
        "raw_min",
        "scale",
    )

    def __init__(self, signal: DbcSignal) -> None:
        if not signal.is_signed or signal.offset != 0 or signal.conversion.is_float:
            raise ValueError(f"signal {signal.name}: expected a signed integer signal with offset 0")
        self.name = signal.name
        self.bits = signal.length
        self.scale = float(signal.scale)
        self.nan_raw = -(1 << (signal.length - 1))
        self.raw_max = (1 << (signal.length - 1)) - 1
        self.raw_min = -self.raw_max
        self.limit = self.raw_max * self.scale
        self.low, self.high = -self.limit, self.limit  # the physical range a frame can carry
        self._to_physical = signal.conversion.raw_to_scaled

    def to_raw(self, value: float) -> tuple[int, bool]:
        """Raw value and whether it saturated; NaN/inf give the reserved marker."""
        if not math.isfinite(value):
            return self.nan_raw, False
        q = value / self.scale  # may overflow to +-inf for huge values: handled below
        if q >= self.raw_max + 0.5:
            return self.raw_max, True
        if q <= self.raw_min - 0.5:
            return self.raw_min, True
        return round(q), False

    def to_physical(self, raw: int) -> float:
        return float(self._to_physical(raw, False))

    def received(self, raw: int) -> float:
        """The physical value of a received raw value; the NaN marker is refused."""
        if raw == self.nan_raw:
            raise _RejectError("non_finite")
        return self.to_physical(raw)


@dataclass(frozen=True)
class FrameLayout:
    """What the codec reads from one built-in profile's DBC file: messages, CRC, value signals.

    ``Encoder`` and ``Decoder`` work on any layout through ``messages``, ``ids``,
    ``crc_of``, ``crc_name``, ``alive_name``, ``pack`` and ``unpack``; a user DBC's layout
    (``hil.links.can.dbcmap.UserLayout``) offers the same.
    """

    messages: dict[str, DbcMessage]
    crc: CrcField
    x1: ValueSignal
    x2: ValueSignal
    u: ValueSignal
    f: ValueSignal
    fault_estimate: ValueSignal
    s: ValueSignal
    mode_raw: dict[str, int]
    mode_name: dict[int, str]
    overruns_max: int  # Overruns sticks here

    crc_name: ClassVar[str | None] = "CRC"
    alive_name: ClassVar[str | None] = "Alive"
    derived_cycle: ClassVar[bool] = False  # the command carries its Cycle
    lockstep_problem: ClassVar[str] = ""  # why lockstep cannot run on this layout ("" : it can)

    @property
    def ids(self) -> FrameIds:
        """The ids frames go out on unless ``[hil.ids]`` moves them."""
        return FrameIds()

    def crc_of(self, kind: str) -> CrcField | None:
        return self.crc

    def pack(self, kind: str, value: FrameValue) -> tuple[dict[str, int], bool]:
        """The raw signals of ``value`` except CRC and Alive, and whether one saturated."""
        if kind == "plant_state":
            x1, sat1 = self.x1.to_raw(value.x1)  # type: ignore[union-attr]
            x2, sat2 = self.x2.to_raw(value.x2)  # type: ignore[union-attr]
            sat = sat1 or sat2
            return {"Flags": _flags(sat, value.safe), "X1": x1, "X2": x2}, sat  # type: ignore[union-attr]
        if kind == "actuator_command":
            v: Any = value
            u, sat = self.u.to_raw(v.u)
            return {
                "Flags": _flags(sat, v.safe),
                "U": u,
                "AckAlive": v.ack_alive,
                "Cycle": v.cycle & _CYCLE_MASK,
            }, sat
        if kind == "fault_truth":
            f, sat = self.f.to_raw(value.f)  # type: ignore[union-attr]
            return {"Flags": _flags(sat, False), "F": f, "Step": value.step & _STEP_MASK}, sat  # type: ignore[union-attr]
        st: Any = value
        try:
            mode = self.mode_raw[st.mode]
        except KeyError:
            raise ValueError(f"mode {st.mode!r} is not in the DBC value table of Mode") from None
        fault_estimate, sat1 = self.fault_estimate.to_raw(st.fault_estimate)
        s, sat2 = self.s.to_raw(st.s)
        signals = {
            "Mode": mode,
            "FaultEstimate": fault_estimate,
            "S": s,
            "Overruns": min(st.overruns, self.overruns_max),
        }
        return signals, sat1 or sat2

    def unpack(self, kind: str, raw: Mapping[str, Any]) -> tuple[FrameValue, int]:
        """The value and flags of a received frame's raw signals; raises ``_RejectError``."""
        if kind == "plant_state":
            flags = raw["Flags"]
            return PlantState(
                self.x1.received(raw["X1"]), self.x2.received(raw["X2"]), bool(flags & _FLAG_SAFE)
            ), flags
        if kind == "actuator_command":
            flags = raw["Flags"]
            u = self.u.received(raw["U"])
            return ActuatorCommand(u, raw["AckAlive"], raw["Cycle"], bool(flags & _FLAG_SAFE)), flags
        if kind == "fault_truth":
            return FaultTruth(self.f.received(raw["F"]), raw["Step"]), raw["Flags"]
        fault_estimate = self.fault_estimate.received(raw["FaultEstimate"])
        s = self.s.received(raw["S"])
        mode = self.mode_name.get(raw["Mode"])
        if mode is None:
            raise _RejectError("invalid_value")
        return ControllerStatus(mode, fault_estimate, s, raw["Overruns"]), 0


def _flags(saturated: bool, safe: bool) -> int:
    return (_FLAG_SATURATED if saturated else 0) | (_FLAG_SAFE if safe else 0)


# The moduli hil.links.checks.plausibility counts Cycle and Step in: a DBC must give them these widths.
_WRAPPING_COUNTERS: Final = {("actuator_command", "Cycle"): 16, ("fault_truth", "Step"): 24}
_CYCLE_MASK: Final = (1 << _WRAPPING_COUNTERS["actuator_command", "Cycle"]) - 1
_STEP_MASK: Final = (1 << _WRAPPING_COUNTERS["fault_truth", "Step"]) - 1


def _header(message: DbcMessage) -> CrcField:
    """Check what the codec relies on in one message's header; return its CRC field."""
    if message.length != _FRAME_LENGTH:
        raise ValueError(f"DBC message {message.name}: length {message.length}, expected 8")
    try:
        crc = CrcField(message.get_signal_by_name("CRC"))
    except ValueError as exc:
        raise ValueError(f"DBC message {message.name}: {exc}") from None
    alive = message.get_signal_by_name("Alive")
    if (alive.length, alive.byte_order, alive.is_signed) != (4, "little_endian", False):
        raise ValueError(f"DBC message {message.name}: Alive must be an unsigned Intel 4-bit counter")
    return crc


@lru_cache(maxsize=8)
def _load_layout(path: Path) -> FrameLayout:
    db = cantools.database.load_file(str(path), strict=True)
    messages = {kind: db.get_message_by_name(name) for kind, name in _MESSAGE_NAMES.items()}
    crcs = {name: _header(message) for name, message in messages.items()}
    crc = crcs["plant_state"]
    if any((c.first, c.end) != (crc.first, crc.end) for c in crcs.values()):
        raise ValueError(f"{path}: the CRC must sit in the same bytes of every message")
    for (kind, name), bits in _WRAPPING_COUNTERS.items():
        if messages[kind].get_signal_by_name(name).length != bits:
            raise ValueError(
                f"{path}: {name} must have {bits} bits (hil.links.checks.plausibility counts modulo 2^{bits})"
            )

    def scaled(kind: str, name: str) -> ValueSignal:
        return ValueSignal(messages[kind].get_signal_by_name(name))

    status = messages["controller_status"]
    choices = status.get_signal_by_name("Mode").choices or {}
    return FrameLayout(
        messages=messages,
        crc=crc,
        x1=scaled("plant_state", "X1"),
        x2=scaled("plant_state", "X2"),
        u=scaled("actuator_command", "U"),
        f=scaled("fault_truth", "F"),
        fault_estimate=scaled("controller_status", "FaultEstimate"),
        s=scaled("controller_status", "S"),
        mode_raw={str(name): int(raw) for raw, name in choices.items()},
        mode_name={int(raw): str(name) for raw, name in choices.items()},
        overruns_max=(1 << status.get_signal_by_name("Overruns").length) - 1,
    )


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
MODES: Final[tuple[str, ...]] = tuple(_DEFAULT.mode_raw)
"""Controller modes of the ``ControllerStatus.Mode`` value table: INIT, RUN, SAFE, STOPPED."""


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class FrameIds:
    """CAN ids of the frame kinds; distinct. Standard 11-bit ids (0..0x7FF), 29-bit ones
    (0..0x1FFFFFFF) for the kinds in ``extended``; None for a kind the layout does not carry
    (a user DBC without FaultTruth or ControllerStatus)."""

    plant_state: int | None = 0x120
    actuator_command: int | None = 0x121
    fault_truth: int | None = 0x122
    controller_status: int | None = 0x123
    extended: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        seen: dict[tuple[int, bool], str] = {}
        for name in KINDS:
            value = getattr(self, name)
            if value is None:
                continue
            ext = name in self.extended
            top, what = (0x1FFFFFFF, "an extended 29-bit") if ext else (0x7FF, "a standard 11-bit")
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= top:
                shown = f"0x{value:X}" if isinstance(value, int) else repr(value)
                raise ValueError(f"FrameIds.{name} = {shown} is not {what} CAN id (0..0x{top:X})")
            if (value, ext) in seen:
                raise ValueError(
                    f"FrameIds.{name} = 0x{value:X} is already used by {seen[value, ext]}; ids must be distinct"
                )
            seen[value, ext] = name

    def by_kind(self) -> dict[str, int]:
        """Map frame kind -> CAN id, for the kinds the layout carries."""
        return {k: getattr(self, k) for k in KINDS if getattr(self, k) is not None}

    def is_extended(self, kind: str) -> bool:
        return kind in self.extended


@dataclass(frozen=True, slots=True)
class PlantState:
    """Sampled plant state; ``safe`` = the plant is applying its safe command."""

    x1: float
    x2: float
    safe: bool = False


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Control input answering the PlantState with Alive ``ack_alive`` (0..15)."""

    u: float
    ack_alive: int
    cycle: int
    safe: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.ack_alive <= 15:
            raise ValueError(f"ack_alive = {self.ack_alive} is not a 4-bit alive counter (0..15)")
        if self.cycle < 0:
            raise ValueError(f"cycle = {self.cycle} must be >= 0")


@dataclass(frozen=True, slots=True)
class FaultTruth:
    """True fault value at plant sample ``step`` (for logs and evaluation only)."""

    f: float
    step: int

    def __post_init__(self) -> None:
        if self.step < 0:
            raise ValueError(f"step = {self.step} must be >= 0")


@dataclass(frozen=True, slots=True)
class ControllerStatus:
    """Controller mode (one of ``MODES``), fault estimate, surface value and overrun count."""

    mode: str
    fault_estimate: float
    s: float
    overruns: int

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode = {self.mode!r} is not one of {', '.join(MODES)}")
        if self.overruns < 0:
            raise ValueError(f"overruns = {self.overruns} must be >= 0")


FrameValue = PlantState | ActuatorCommand | FaultTruth | ControllerStatus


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

    def __init__(self, ids: FrameIds | None = None, dbc_path: LayoutSource = DEFAULT_DBC) -> None:
        self._layout = frame_layout(dbc_path)
        self.ids = ids = ids or self._layout.ids
        self._id = ids.by_kind()
        self._alive = dict.fromkeys(KINDS, 0)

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

    @property
    def ok(self) -> bool:
        """True when the frame was accepted."""
        return self.reject is None


class Decoder:
    """Checks and decodes received frames, keeping per-kind counter state and counts.

    ``sequence`` gives the alive-counter rules (``hil.links.checks.e2e.SequenceSettings``), one for all
    kinds or one per kind; the default accepts exactly the next counter and the first frame
    at once, as a single in-order stream needs. ``dbc_path`` is the layout, as for ``Encoder``. ``plausibility`` adds the limits and
    change-per-sample checks (none by default). ``stats`` counts ``accepted``, each reason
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
    ) -> None:
        self._layout = frame_layout(dbc_path)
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
        if plaus is not None and not within_limits(plaus, kind, value):
            return self._reject(kind, "implausible", alive)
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
            and not plausible_step(plaus, kind, value, prev, verdict.lost + 1)
        ):
            return self._reject(kind, "implausible", alive)
        if counted:
            seq.accept(alive, data, now)
        self._last[kind] = value
        self.stats["accepted"] += 1
        self.stats["lost"] += verdict.lost
        return DecodeResult(
            kind, value, alive, flags, bool(flags & _FLAG_SATURATED), verdict.lost, status=status
        )

    def _reject(self, kind: str | None, reason: str, alive: int | None = None) -> DecodeResult:
        self.stats[reason] += 1
        return DecodeResult(kind, alive=alive, reject=reason)
