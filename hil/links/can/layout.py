"""The frame layout of a built-in E2E profile, read from its DBC: signals, CRC, ids.

``FrameLayout`` is what ``hil.links.can.codec``'s ``Encoder`` and ``Decoder`` pack and unpack
through (a user DBC's ``hil.links.can.dbcmap.UserLayout`` offers the same); the CRCs and the
value signals' saturation and not-a-number rules live here, beside the DBC access, so that the
codec and the user-DBC mapping both build on this module and neither on the other.
"""

from __future__ import annotations

import binascii
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Final

import cantools
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from hil.values import KINDS, ActuatorCommand, ControllerStatus, FaultTruth, FrameValue, PlantState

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
