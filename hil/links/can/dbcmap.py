"""Your own frame layout: a scenario's ``[hil.dbc]`` table maps the loop's values onto a user DBC.

::

    [hil.dbc]
    file = "actuator.dbc"     # relative to the scenario file
    state = "RollState"       # the message carrying the plant states
    x1 = "Angle"
    x2 = "Rate"
    command = "AileronCmd"    # the message carrying the command
    u = "Torque"
    e2e = "none"              # or "hil"
    # optional: command_safe, state_safe (safe flags); status, mode, fault_estimate, s,
    # overruns (ControllerStatus); fault, f, step (FaultTruth); crc, alive, ack (e2e = "hil")

The DBC stays the one source of the layout: ids (standard or extended), byte order,
signedness, scale, offset and the range ``[min|max]`` all come from it; cantools packs and
unpacks every frame. What the mapping adds:

* **Ranges.** A value is sent within its signal's DBC range (intersected with what the raw
  field holds): beyond it, it saturates at the edge (``EncodedFrame.saturated``), never
  wraps. A receiver refuses a raw value outside that range as ``invalid_value`` and a NaN
  or infinity of a float signal as ``non_finite``; a value at an edge is reported as
  saturated (``DecodeResult.saturated``: a user frame has no flag saying so). An integer
  signal cannot carry NaN: encoding one raises ``ValueError`` (an infinity saturates; the
  nodes never send NaN:
  the plant stops on a non-finite state, the controller turns a non-finite command into
  its safe command).
* **E2E.** ``e2e = "none"``: no CRC, no alive counter, so neither corruption nor a
  repeated frame can be told; every frame is new, and the receivers check the values only
  (DBC range, ``[hil.plausibility]`` limits and rates of change). ``e2e = "hil"``: the
  built-in protection, in signals the mapping names: ``crc`` (an unsigned Intel 8- or
  16-bit signal on whole bytes: CRC-8 SAE J1850 or CRC-16/CCITT-FALSE over the data id, the
  message's DBC id low byte then high byte, then every other payload byte) and ``alive`` (an
  unsigned 4-bit counter), by the same names in every mapped message, and optionally
  ``ack``, a 4-bit signal of the command echoing the alive counter of the state it answers.
* **Lockstep** needs ``e2e = "hil"`` and ``ack``: the plant waits for the command that
  answers its state, and without counters it cannot tell a repeated command from a new one.
  Otherwise ``--lockstep`` is a config error (``lockstep_problem`` says why).
* **Safe flags.** ``command_safe`` (a signal of the command) and ``state_safe`` (of the
  state): integer signals holding raw 0 and 1 (1-bit or wider; nonzero = safe), set when the
  controller sends its safe command and when the plant applies its own. A safe command is
  exempt from the plant's check of the rate of change of u (``du_rate``), and so is the first
  command after it, as on the built-in layout (entering and leaving SAFE are legitimate
  jumps). Without ``command_safe`` a command is safe when its value is the scenario's safe
  command (``[hil] safe_command``) to the bit: so the jump to it is not refused as
  implausible and the plant applies its own safe command (the same value). The u signal
  must then carry the safe command exactly (checked on load; 0 is carried whenever the
  offset is a whole number of resolutions); a computed command that happens to equal it is
  taken for a safe one too, which only spares it and the next command the ``du_rate`` check.
  Without ``state_safe`` states say not safe.
* **Optional frames.** ``fault`` (a message) with ``f`` and ``step`` (an unsigned 24-bit
  sample counter) carries FaultTruth; without it the log has no ``f`` column and
  fault-error criteria are skipped. ``status`` (a message) carries ControllerStatus, in the
  signals ``mode``, ``fault_estimate``, ``s`` and ``overruns``, each optional (an unmapped
  one is sent as its initial value). ``mode`` is an integer signal: with a DBC value table
  that names INIT, RUN, SAFE and STOPPED, their raw values; without one, the built-in
  numbering (INIT 0, RUN 1, SAFE 2, STOPPED 3, as ``configs/hil.dbc``). ``fault_estimate``
  and ``s`` saturate at their DBC ranges (a NaN on an integer signal goes out as the
  signal's initial value), ``overruns`` sticks at its largest value. Without ``status``
  no ControllerStatus is sent.
* **Unmapped signals** of a mapped message are sent as their DBC initial value
  (``GenSigStartValue``), else raw 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Final

import cantools
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from hil.links.can.layout import _FLAG_SATURATED, CrcField, FrameIds, _RejectError
from hil.values import MODES, ActuatorCommand, ControllerStatus, FaultTruth, FrameValue, PlantState

E2E_MODES: Final = ("none", "hil")
_STEP_BITS: Final = 24  # hil.links.checks.plausibility counts plant samples modulo 2^24


class MappingError(ValueError):
    """A mapping problem, with the ``[hil.dbc]`` key it is about."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class DbcMapping:
    """A ``[hil.dbc]`` table: the DBC file and the names of messages and signals."""

    file: Path
    state: str
    x1: str
    x2: str
    command: str
    u: str
    e2e: str = "none"
    crc: str | None = None
    alive: str | None = None
    ack: str | None = None
    fault: str | None = None
    f: str | None = None
    step: str | None = None
    command_safe: str | None = None
    state_safe: str | None = None
    status: str | None = None
    mode: str | None = None
    fault_estimate: str | None = None
    s: str | None = None
    overruns: str | None = None
    # Not a key of the table: [hil] safe_command, which a command without a safe flag is told by.
    safe_command: float = field(default=0.0, metadata={"key": False})

    REQUIRED: ClassVar[tuple[str, ...]] = ("file", "state", "x1", "x2", "command", "u")


MAPPING_KEYS: Final = tuple(f.name for f in fields(DbcMapping) if f.metadata.get("key", True))


def mapping_from_table(base: Path, table: Mapping[str, Any], safe_command: float = 0.0) -> DbcMapping:
    """The mapping of a ``[hil.dbc]`` table, ``file`` relative to ``base`` (the scenario's
    folder), checked against the DBC; raises ``MappingError``. ``safe_command`` is the
    scenario's (``[hil] safe_command``): without ``command_safe`` it tells safe commands."""
    for key, value in table.items():
        if key not in MAPPING_KEYS:
            raise MappingError(key, f"unknown key; expected one of {', '.join(MAPPING_KEYS)}")
        if not isinstance(value, str) or not value:
            raise MappingError(key, f"expected a name (a non-empty string), got {value!r}")
    for key in DbcMapping.REQUIRED:
        if key not in table:
            raise MappingError(key, "missing value")
    values = dict(table)
    values["file"] = (base / values["file"]).resolve()
    mapping = DbcMapping(**values, safe_command=float(safe_command))
    user_layout(mapping)  # every name, and what the codec needs of each signal
    return mapping


class UserSignal:
    """Raw <-> physical conversion of one user signal: scale, offset and range as the DBC says."""

    __slots__ = ("high", "initial", "is_float", "low", "name", "offset", "raw_high", "raw_low", "scale")

    def __init__(self, signal: DbcSignal) -> None:
        self.name = signal.name
        self.initial = signal.raw_initial or 0  # raw, what an unmapped signal is sent as
        self.scale = float(signal.scale)
        self.offset = float(signal.offset)
        if self.scale <= 0:
            raise ValueError(f"signal {signal.name}: scale {signal.scale:g}, expected > 0")
        self.is_float = bool(signal.is_float)
        low = -math.inf if signal.minimum is None else float(signal.minimum)
        high = math.inf if signal.maximum is None else float(signal.maximum)
        if self.is_float:
            self.raw_low = self.raw_high = 0
            self.low, self.high = low, high
            return
        bits = signal.length
        raw_min, raw_max = (
            (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signal.is_signed else (0, (1 << bits) - 1)
        )
        eps = 1e-9  # a DBC range written in decimals sits on the raw grid up to rounding
        self.raw_low = max(raw_min, math.ceil((low - self.offset) / self.scale - eps))
        self.raw_high = min(raw_max, math.floor((high - self.offset) / self.scale + eps))
        if self.raw_low > self.raw_high:
            raise ValueError(f"signal {signal.name}: its range [{low:g}|{high:g}] holds no raw value")
        self.low, self.high = self._physical(self.raw_low), self._physical(self.raw_high)

    @property
    def limit(self) -> float:
        """Largest |value| the signal carries."""
        return max(abs(self.low), abs(self.high))

    def _physical(self, raw: float) -> float:
        return raw * self.scale + self.offset

    def to_raw(self, value: float) -> tuple[float, bool]:
        """Raw value and whether it saturated at the edge of the range."""
        if self.is_float:
            if math.isnan(value):
                return value, False  # carried, and refused by the receiver
            clamped = min(max(value, self.low), self.high)
            return (clamped - self.offset) / self.scale, clamped != value
        if math.isnan(value):  # an infinity saturates below, as any value beyond the range
            raise ValueError(f"signal {self.name} is an integer signal: it cannot carry {value}")
        q = (value - self.offset) / self.scale
        if q >= self.raw_high + 0.5:
            return self.raw_high, True
        if q <= self.raw_low - 0.5:
            return self.raw_low, True
        return min(max(round(q), self.raw_low), self.raw_high), False

    def received(self, raw: float) -> tuple[float, bool]:
        """The physical value of a received raw value and whether it sits at an edge."""
        if self.is_float:
            value = self._physical(raw)
            if not math.isfinite(value):
                raise _RejectError("non_finite")
            if not self.low <= value <= self.high:
                raise _RejectError("invalid_value")
            return value, value in (self.low, self.high)
        if not self.raw_low <= raw <= self.raw_high:
            raise _RejectError("invalid_value")
        return self._physical(raw), raw in (self.raw_low, self.raw_high)


@dataclass(frozen=True)
class StatusSignals:
    """The ControllerStatus signals a mapping names (``status``, each signal optional).

    ``mode_raw`` maps a mode name to the raw value sent: the signal's DBC value table where
    it has one (by the mode names), else the built-in numbering (``configs/hil.dbc``: INIT 0,
    RUN 1, SAFE 2, STOPPED 3).
    """

    mode: str | None
    mode_raw: dict[str, int]
    fault_estimate: UserSignal | None
    s: UserSignal | None
    overruns: UserSignal | None

    @property
    def mode_name(self) -> dict[int, str]:
        return {raw: name for name, raw in self.mode_raw.items()}


@dataclass(frozen=True)
class UserLayout:
    """A user DBC read through its mapping; serves ``Encoder``/``Decoder`` as ``FrameLayout`` does."""

    mapping: DbcMapping
    messages: dict[str, DbcMessage]  # only the kinds the mapping carries
    ids: FrameIds  # the DBC's
    crcs: dict[str, CrcField]  # empty without E2E
    x1: UserSignal
    x2: UserSignal
    u: UserSignal
    f: UserSignal | None
    fill: dict[str, dict[str, float]]  # kind -> unmapped signal -> raw value sent
    status: StatusSignals | None = None  # None: ControllerStatus is not sent

    derived_cycle: ClassVar[bool] = True  # no Cycle signal: the decoder counts commands

    @property
    def crc_name(self) -> str | None:
        return self.mapping.crc

    @property
    def alive_name(self) -> str | None:
        return self.mapping.alive

    @property
    def lockstep_problem(self) -> str:
        m = self.mapping
        if m.e2e != "hil":
            return (
                f'lockstep needs e2e = "hil" (now "{m.e2e}"): without alive counters the plant '
                "cannot tell a repeated command from a new one"
            )
        if m.ack is None:
            return (
                "lockstep needs 'ack': the command's signal echoing the alive counter of the state it answers"
            )
        return ""

    def crc_of(self, kind: str) -> CrcField | None:
        return self.crcs.get(kind)

    def pack(self, kind: str, value: FrameValue) -> tuple[dict[str, float], bool]:
        m = self.mapping
        signals = dict(self.fill[kind])
        pairs: list[tuple[UserSignal, float]]
        v: Any = value
        if kind == "plant_state":
            pairs = [(self.x1, v.x1), (self.x2, v.x2)]
            if m.state_safe is not None:
                signals[m.state_safe] = 1 if v.safe else 0
        elif kind == "actuator_command":
            pairs = [(self.u, v.u)]
            if m.ack is not None:
                signals[m.ack] = v.ack_alive
            if m.command_safe is not None:
                signals[m.command_safe] = 1 if v.safe else 0
        elif kind == "controller_status":
            return self._pack_status(signals, v)
        else:  # fault_truth
            pairs = [(self.f, v.f)]  # type: ignore[list-item]
            signals[m.step] = v.step & ((1 << _STEP_BITS) - 1)  # type: ignore[index]
        saturated = False
        for signal, x in pairs:
            signals[signal.name], sat = signal.to_raw(x)
            saturated = saturated or sat
        return signals, saturated

    def _pack_status(self, signals: dict[str, float], st: ControllerStatus) -> tuple[dict[str, float], bool]:
        sm: StatusSignals = self.status  # type: ignore[assignment]
        if sm.mode is not None:
            signals[sm.mode] = sm.mode_raw[st.mode]
        saturated = False
        for signal, x in ((sm.fault_estimate, st.fault_estimate), (sm.s, st.s), (sm.overruns, st.overruns)):
            if signal is None:
                continue
            if math.isnan(x) and not signal.is_float:
                signals[signal.name] = signal.initial  # an integer signal cannot carry NaN
                continue
            signals[signal.name], sat = signal.to_raw(x)
            saturated = saturated or sat
        return signals, saturated

    def unpack(self, kind: str, raw: Mapping[str, Any]) -> tuple[FrameValue, int]:
        m = self.mapping
        if kind == "plant_state":
            (x1, e1), (x2, e2) = self.x1.received(raw[self.x1.name]), self.x2.received(raw[self.x2.name])
            safe = m.state_safe is not None and raw[m.state_safe] != 0
            return PlantState(x1, x2, safe), _FLAG_SATURATED if e1 or e2 else 0
        if kind == "actuator_command":
            u, edge = self.u.received(raw[self.u.name])
            ack = int(raw[m.ack]) if m.ack is not None else 0
            # Without a flag a command is safe when it is the safe command to the bit (the
            # signal carries it exactly: checked on load); with one, when the flag is nonzero.
            safe = raw[m.command_safe] != 0 if m.command_safe is not None else u == m.safe_command
            return ActuatorCommand(u, ack, 0, safe), _FLAG_SATURATED if edge else 0
        if kind == "controller_status":
            return self._unpack_status(raw), 0
        f, edge = self.f.received(raw[self.f.name])  # type: ignore[union-attr]
        return FaultTruth(f, int(raw[m.step])), _FLAG_SATURATED if edge else 0  # type: ignore[index]

    def _unpack_status(self, raw: Mapping[str, Any]) -> ControllerStatus:
        """Unmapped fields read INIT, NaN, NaN and 0."""
        sm: StatusSignals = self.status  # type: ignore[assignment]
        mode = "INIT"
        if sm.mode is not None:
            found = sm.mode_name.get(int(raw[sm.mode]))
            if found is None:
                raise _RejectError("invalid_value")
            mode = found
        fault_estimate = (
            sm.fault_estimate.received(raw[sm.fault_estimate.name])[0] if sm.fault_estimate else math.nan
        )
        s = sm.s.received(raw[sm.s.name])[0] if sm.s else math.nan
        overruns = round(sm.overruns.received(raw[sm.overruns.name])[0]) if sm.overruns else 0
        return ControllerStatus(mode, fault_estimate, s, max(overruns, 0))


# kind -> the mapping key naming its message, and the keys naming its value signals
_MESSAGE_KEYS: Final = {
    "plant_state": "state",
    "actuator_command": "command",
    "fault_truth": "fault",
    "controller_status": "status",
}
_STATUS_KEYS: Final = ("mode", "fault_estimate", "s", "overruns")
_FLAG_KEYS: Final = {"command_safe": "actuator_command", "state_safe": "plant_state"}


def _signal(file: str, message: DbcMessage, key: str, name: str) -> DbcSignal:
    for signal in message.signals:
        if signal.name == name:
            return signal
    names = ", ".join(s.name for s in message.signals)
    raise MappingError(key, f"message '{message.name}' of {file} has no signal '{name}' (signals: {names})")


def _check(key: str, file: str, message: DbcMessage, signal: DbcSignal, fn: Any) -> Any:
    try:
        return fn(signal)
    except ValueError as exc:
        raise MappingError(key, f"message '{message.name}' of {file}: {exc}") from None


@lru_cache(maxsize=8)
def user_layout(m: DbcMapping) -> UserLayout:
    """Read ``m.file`` and check every name of the mapping; raises ``MappingError``."""
    file = m.file.name
    if m.e2e not in E2E_MODES:
        raise MappingError("e2e", f"expected one of {', '.join(repr(e) for e in E2E_MODES)}, got {m.e2e!r}")
    try:
        db = cantools.database.load_file(str(m.file), strict=True)
    except OSError as exc:
        raise MappingError("file", f"cannot read {m.file} ({exc.strerror or exc})") from None
    except Exception as exc:  # cantools raises its own parse errors, and more
        raise MappingError(
            "file", f"{m.file} is not a valid DBC file ({type(exc).__name__}: {exc})"
        ) from None
    by_name = {msg.name: msg for msg in db.messages}
    e2e_keys = ("crc", "alive")
    if m.e2e == "hil":
        for key in e2e_keys:
            if getattr(m, key) is None:
                raise MappingError(
                    key, 'missing value: e2e = "hil" needs the names of its crc and alive signals'
                )
    else:
        for key in (*e2e_keys, "ack"):
            if getattr(m, key) is not None:
                raise MappingError(key, f'only with e2e = "hil" (now "{m.e2e}")')
    fault_keys = ("fault", "f", "step")
    given = [k for k in fault_keys if getattr(m, k) is not None]
    if given and len(given) != len(fault_keys):
        missing = next(k for k in fault_keys if getattr(m, k) is None)
        raise MappingError(missing, f"missing value: FaultTruth needs all of {', '.join(fault_keys)}")
    if m.status is None:
        for key in _STATUS_KEYS:
            if getattr(m, key) is not None:
                raise MappingError(key, "only with 'status' (the message carrying ControllerStatus)")

    messages: dict[str, DbcMessage] = {}
    for kind, key in _MESSAGE_KEYS.items():
        name = getattr(m, key)
        if name is None:
            continue
        if name not in by_name:
            raise MappingError(
                key, f"{file} has no message '{name}' (messages: {', '.join(sorted(by_name))})"
            )
        messages[kind] = by_name[name]
    if len({id(msg) for msg in messages.values()}) != len(messages):
        raise MappingError("command", "state, command, fault and status must name different messages")

    def value(kind: str, key: str) -> UserSignal:
        message = messages[kind]
        return _check(key, file, message, _signal(file, message, key, getattr(m, key)), UserSignal)

    x1, x2, u = value("plant_state", "x1"), value("plant_state", "x2"), value("actuator_command", "u")
    f = value("fault_truth", "f") if "fault_truth" in messages else None
    mapped: dict[str, set[str]] = {
        "plant_state": {x1.name, x2.name},
        "actuator_command": {u.name},
        "fault_truth": {f.name} if f is not None else set(),
    }
    if f is not None:
        message = messages["fault_truth"]
        step = _signal(file, message, "step", m.step)  # type: ignore[arg-type]
        if (step.length, step.is_signed, step.is_float) != (_STEP_BITS, False, False):
            raise MappingError(
                "step",
                f"message '{message.name}' of {file}: signal '{step.name}' must be an unsigned "
                f"{_STEP_BITS}-bit integer (hil counts plant samples modulo 2^{_STEP_BITS})",
            )
        mapped["fault_truth"].add(step.name)

    for key, kind in _FLAG_KEYS.items():
        if getattr(m, key) is not None:
            mapped[kind].add(_flag(file, messages[kind], key, getattr(m, key), mapped[kind]).name)
    if m.command_safe is None:
        _check_safe_carried(file, messages["actuator_command"], u, m.safe_command)
    status = None
    if "controller_status" in messages:
        status = _status_signals(file, messages["controller_status"], m)
        mapped["controller_status"] = {
            name
            for name in (
                status.mode,
                *(sig.name for sig in (status.fault_estimate, status.s, status.overruns) if sig is not None),
            )
            if name is not None
        }

    crcs: dict[str, CrcField] = {}
    if m.e2e == "hil":
        for kind, message in messages.items():
            crc = _signal(file, message, "crc", m.crc)  # type: ignore[arg-type]
            crcs[kind] = _check("crc", file, message, crc, lambda s, n=message.length: CrcField(s, n))
            alive = _signal(file, message, "alive", m.alive)  # type: ignore[arg-type]
            if (alive.length, alive.is_signed, alive.is_float) != (4, False, False):
                raise MappingError(
                    "alive",
                    f"message '{message.name}' of {file}: signal '{alive.name}' must be an unsigned 4-bit counter",
                )
            mapped[kind] |= {crc.name, alive.name}
        if m.ack is not None:
            message = messages["actuator_command"]
            ack = _signal(file, message, "ack", m.ack)
            if (ack.length, ack.is_signed, ack.is_float) != (4, False, False):
                raise MappingError(
                    "ack",
                    f"message '{message.name}' of {file}: signal '{ack.name}' must be an unsigned 4-bit counter",
                )
            mapped["actuator_command"].add(ack.name)

    extended = frozenset(kind for kind, msg in messages.items() if msg.is_extended_frame)
    try:
        ids = FrameIds(
            **{kind: messages[kind].frame_id if kind in messages else None for kind in _MESSAGE_KEYS},
            extended=extended,
        )
    except ValueError as exc:
        raise MappingError("file", f"{file}: {exc}") from None
    fill = {
        kind: {s.name: s.raw_initial or 0 for s in message.signals if s.name not in mapped[kind]}
        for kind, message in messages.items()
    }
    return UserLayout(m, messages, ids, crcs, x1, x2, u, f, fill, status)


def _flag(file: str, message: DbcMessage, key: str, name: str, taken: set[str]) -> DbcSignal:
    """A safe-flag signal: an integer signal that holds raw 0 and 1 (nonzero = safe)."""
    signal = _signal(file, message, key, name)
    where = f"message '{message.name}' of {file}: signal '{name}'"
    if name in taken:
        raise MappingError(key, f"{where} already carries another value")
    if signal.is_float or (signal.is_signed and signal.length < 2):
        raise MappingError(key, f"{where} must be an integer signal holding raw 0 and 1 (nonzero = safe)")
    return signal


def _check_safe_carried(file: str, message: DbcMessage, u: UserSignal, safe: float) -> None:
    """Without a safe flag a safe command is told by its value: the signal must carry it exactly."""
    raw, _ = u.to_raw(safe)
    signals = {s.name: 0 for s in message.signals}
    signals[u.name] = raw
    data = message.encode(signals, scaling=False, strict=False)
    carried = u._physical(message.decode(data, decode_choices=False, scaling=False)[u.name])
    if carried != safe:
        raise MappingError(
            "command_safe",
            f"missing value: message '{message.name}' of {file}: signal '{u.name}' cannot carry the "
            f"safe command {safe:g} exactly (nearest {carried!r}), so a safe command cannot be told by "
            "its value; name a safe flag signal or put [hil] safe_command on the signal's grid",
        )


def _status_signals(file: str, message: DbcMessage, m: DbcMapping) -> StatusSignals:
    def value(key: str) -> UserSignal | None:
        name = getattr(m, key)
        if name is None:
            return None
        return _check(key, file, message, _signal(file, message, key, name), UserSignal)

    mode_raw: dict[str, int] = {}
    if m.mode is not None:
        signal = _signal(file, message, "mode", m.mode)
        where = f"message '{message.name}' of {file}: signal '{signal.name}'"
        if signal.is_float:
            raise MappingError("mode", f"{where} must be an integer signal")
        if signal.choices:
            names = {str(name): int(raw) for raw, name in signal.choices.items()}
            missing = [mode for mode in MODES if mode not in names]
            if missing:
                raise MappingError(
                    "mode",
                    f"{where}: its value table has no {', '.join(missing)} "
                    f"(it must name the modes {', '.join(MODES)})",
                )
            mode_raw = {mode: names[mode] for mode in MODES}
        else:
            mode_raw = {mode: raw for raw, mode in enumerate(MODES)}  # the built-in numbering
        limits = _check("mode", file, message, signal, UserSignal)
        outside = [mode for mode, raw in mode_raw.items() if not limits.raw_low <= raw <= limits.raw_high]
        if outside:
            raise MappingError(
                "mode",
                f"{where} cannot hold the raw value of {', '.join(outside)} "
                f"({', '.join(f'{mode} = {mode_raw[mode]}' for mode in outside)})",
            )
    overruns = value("overruns")
    if overruns is not None and overruns.is_float:
        raise MappingError(
            "overruns", f"message '{message.name}' of {file}: signal '{m.overruns}' must be an integer signal"
        )
    return StatusSignals(m.mode, mode_raw, value("fault_estimate"), value("s"), overruns)
