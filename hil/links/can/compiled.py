"""The built-in frame layouts compiled to bit masks: the codec's fast path, read from cantools.

``hil.links.can.layout.FrameLayout`` reads a built-in profile's DBC through cantools; this
module turns what cantools read (each signal's start bit, length, byte order, sign, scale and
offset, nothing described again by hand) into shifts and masks over the frame as one
little-endian integer, once per layout. Packing a frame is then a few shifts and ors and one
``int.to_bytes``; unpacking one ``int.from_bytes`` and a shift and mask per signal, with no
dict in between. The result is bit for bit what cantools' ``Message.encode``/``decode``
(``scaling=False``) give, which ``tests/test_compiled_codec.py`` checks over random values
of every signal and over the decoder's reject cases; ``Encoder(compiled=False)`` and
``Decoder(compiled=False)`` keep the cantools path callable beside it
(``benchmarks/bench_codec.py``).

Only Intel (little-endian) signals are compiled, as every signal of the built-in DBCs is; a
layout with another is refused here and stays on the cantools path. A user DBC
(``hil.links.can.dbcmap``) is never compiled: cantools decodes it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Final

from hil.links.can.layout import FrameLayout, ValueSignal, _RejectError
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, PlantState

if TYPE_CHECKING:
    from cantools.database.can import Message as DbcMessage
    from cantools.database.can import Signal as DbcSignal

__all__ = ["BitField", "CompiledLayout", "CompiledMessage", "compiled_layout"]

_FLAG_SATURATED: Final = 0x1
_FLAG_SAFE: Final = 0x2


class BitField:
    """One signal as a shift and a mask over the frame read as a little-endian integer."""

    __slots__ = ("length", "mask", "name", "offset", "scale", "shift", "sign", "signed", "span")

    def __init__(self, signal: DbcSignal, frame_bytes: int) -> None:
        if signal.byte_order != "little_endian":
            raise ValueError(f"signal {signal.name}: only Intel (little-endian) signals are compiled")
        if signal.conversion.is_float or signal.start + signal.length > 8 * frame_bytes:
            raise ValueError(f"signal {signal.name}: not an integer signal inside the frame")
        self.name: str = signal.name
        self.shift: int = signal.start  # Intel: the start bit is the least significant bit
        self.length: int = signal.length
        self.mask: int = (1 << signal.length) - 1
        self.signed: bool = bool(signal.is_signed)
        self.sign: int = 1 << (signal.length - 1) if signal.is_signed else 0  # the sign bit
        self.span: int = 1 << signal.length  # subtracted from a raw value with its sign bit set
        self.scale: Any = signal.conversion.scale  # cantools' own objects: the same arithmetic
        self.offset: Any = signal.conversion.offset

    def get(self, word: int) -> int:
        """The raw value of this signal in ``word``."""
        raw = (word >> self.shift) & self.mask
        return raw - self.span if raw & self.sign else raw

    def put(self, raw: int) -> int:
        """``raw`` (two's complement for a negative value) at this signal's bits."""
        return (raw & self.mask) << self.shift

    def physical(self, raw: int) -> Any:
        """cantools' ``raw_to_scaled``: ``raw * scale + offset``."""
        return raw * self.scale + self.offset


class CompiledMessage:
    """All signals of one DBC message as ``BitField``s: ``pack``/``unpack`` a raw-value mapping
    as cantools' ``encode(..., scaling=False)``/``decode(..., scaling=False)`` do."""

    __slots__ = ("fields", "frame_id", "length", "name")

    def __init__(self, message: DbcMessage) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.fields: dict[str, BitField] = {s.name: BitField(s, message.length) for s in message.signals}

    def pack(self, raw: Mapping[str, int]) -> bytes:
        word = 0
        for name, f in self.fields.items():
            word |= (int(raw[name]) & f.mask) << f.shift
        return word.to_bytes(self.length, "little")

    def unpack(self, data: bytes, scaling: bool = False) -> dict[str, Any]:
        word = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        for name, f in self.fields.items():
            raw = (word >> f.shift) & f.mask
            if raw & f.sign:
                raw -= f.span
            out[name] = f.physical(raw) if scaling else raw
        return out


def _value_reader(
    field: BitField, signal: ValueSignal, reject: Callable[[str], Exception]
) -> Callable[[int], float]:
    """``ValueSignal.received`` over the frame word: the raw value, the NaN marker refused."""
    shift, mask, sign, span = field.shift, field.mask, field.sign, field.span
    nan_raw, scale, offset = signal.nan_raw, field.scale, field.offset

    def read(word: int) -> float:
        raw = (word >> shift) & mask
        if raw & sign:
            raw -= span
        if raw == nan_raw:
            raise reject("non_finite")
        return float(raw * scale + offset)

    return read


class CompiledLayout:
    """A ``FrameLayout`` compiled: per frame kind an ``encode(value, alive) -> (payload, saturated)``
    (the CRC bytes 0, filled in by ``CrcField.stamp``) and a ``decode(data) -> (value, flags, alive)``
    raising the layout's reject error, the same as ``FrameLayout.pack`` + cantools ``encode`` and
    cantools ``decode`` + ``FrameLayout.unpack``."""

    def __init__(self, layout: FrameLayout, reject: Callable[[str], Exception]) -> None:
        self.messages = {kind: CompiledMessage(m) for kind, m in layout.messages.items()}
        self.encode: dict[str, Callable[[Any, int], tuple[bytes, bool]]] = {}
        self.decode: dict[str, Callable[[bytes], tuple[Any, int, int]]] = {}
        for kind in self.messages:
            enc, dec = getattr(self, f"_{kind}")(layout, self.messages[kind].fields, reject)
            self.encode[kind], self.decode[kind] = enc, dec

    # Each kind: the signals FrameLayout.pack/unpack name, at the bits cantools read.
    @staticmethod
    def _plant_state(layout: FrameLayout, fields: Mapping[str, BitField], reject: Any) -> tuple[Any, Any]:
        a, fl, s1, s2 = fields["Alive"], fields["Flags"], fields["X1"], fields["X2"]
        a_sh, a_m, fl_sh, fl_m = a.shift, a.mask, fl.shift, fl.mask
        s1_sh, s1_m, s2_sh, s2_m = s1.shift, s1.mask, s2.shift, s2.mask
        raw1, raw2 = layout.x1.to_raw, layout.x2.to_raw
        read1, read2 = _value_reader(s1, layout.x1, reject), _value_reader(s2, layout.x2, reject)

        def encode(value: PlantState, alive: int) -> tuple[bytes, bool]:
            x1, sat1 = raw1(value.x1)
            x2, sat2 = raw2(value.x2)
            sat = sat1 or sat2
            flags = (_FLAG_SATURATED if sat else 0) | (_FLAG_SAFE if value.safe else 0)
            word = (
                ((alive & a_m) << a_sh)
                | ((flags & fl_m) << fl_sh)
                | ((x1 & s1_m) << s1_sh)
                | ((x2 & s2_m) << s2_sh)
            )
            return word.to_bytes(8, "little"), sat

        def decode(data: bytes) -> tuple[PlantState, int, int]:
            word = int.from_bytes(data, "little")
            flags = (word >> fl_sh) & fl_m
            return PlantState(read1(word), read2(word), bool(flags & _FLAG_SAFE)), flags, (word >> a_sh) & a_m

        return encode, decode

    @staticmethod
    def _actuator_command(
        layout: FrameLayout, fields: Mapping[str, BitField], reject: Any
    ) -> tuple[Any, Any]:
        from hil.links.can.layout import _CYCLE_MASK

        a, fl, su, ack, cyc = (fields[n] for n in ("Alive", "Flags", "U", "AckAlive", "Cycle"))
        a_sh, a_m, fl_sh, fl_m, u_sh, u_m = a.shift, a.mask, fl.shift, fl.mask, su.shift, su.mask
        ack_sh, ack_m, c_sh, c_m = ack.shift, ack.mask, cyc.shift, cyc.mask
        raw_u, read_u = layout.u.to_raw, _value_reader(su, layout.u, reject)

        def encode(value: ActuatorCommand, alive: int) -> tuple[bytes, bool]:
            u, sat = raw_u(value.u)
            flags = (_FLAG_SATURATED if sat else 0) | (_FLAG_SAFE if value.safe else 0)
            word = (
                ((alive & a_m) << a_sh)
                | ((flags & fl_m) << fl_sh)
                | ((u & u_m) << u_sh)
                | ((value.ack_alive & ack_m) << ack_sh)
                | (((value.cycle & _CYCLE_MASK) & c_m) << c_sh)
            )
            return word.to_bytes(8, "little"), sat

        def decode(data: bytes) -> tuple[ActuatorCommand, int, int]:
            word = int.from_bytes(data, "little")
            flags = (word >> fl_sh) & fl_m
            u = read_u(word)
            value = ActuatorCommand(
                u, (word >> ack_sh) & ack_m, (word >> c_sh) & c_m, bool(flags & _FLAG_SAFE)
            )
            return value, flags, (word >> a_sh) & a_m

        return encode, decode

    @staticmethod
    def _fault_truth(layout: FrameLayout, fields: Mapping[str, BitField], reject: Any) -> tuple[Any, Any]:
        from hil.links.can.layout import _STEP_MASK

        a, fl, sf, st = (fields[n] for n in ("Alive", "Flags", "F", "Step"))
        a_sh, a_m, fl_sh, fl_m, f_sh, f_m, st_sh, st_m = (
            a.shift, a.mask, fl.shift, fl.mask, sf.shift, sf.mask, st.shift, st.mask
        )  # fmt: skip
        raw_f, read_f = layout.f.to_raw, _value_reader(sf, layout.f, reject)

        def encode(value: FaultTruth, alive: int) -> tuple[bytes, bool]:
            f, sat = raw_f(value.f)
            flags = _FLAG_SATURATED if sat else 0
            word = (
                ((alive & a_m) << a_sh)
                | ((flags & fl_m) << fl_sh)
                | ((f & f_m) << f_sh)
                | (((value.step & _STEP_MASK) & st_m) << st_sh)
            )
            return word.to_bytes(8, "little"), sat

        def decode(data: bytes) -> tuple[FaultTruth, int, int]:
            word = int.from_bytes(data, "little")
            value = FaultTruth(read_f(word), (word >> st_sh) & st_m)
            return value, (word >> fl_sh) & fl_m, (word >> a_sh) & a_m

        return encode, decode

    @staticmethod
    def _controller_status(
        layout: FrameLayout, fields: Mapping[str, BitField], reject: Any
    ) -> tuple[Any, Any]:
        a, md, sfe, ss, ov = (fields[n] for n in ("Alive", "Mode", "FaultEstimate", "S", "Overruns"))
        a_sh, a_m, md_sh, md_m, ov_sh, ov_m = a.shift, a.mask, md.shift, md.mask, ov.shift, ov.mask
        fe_sh, fe_m, s_sh, s_m = sfe.shift, sfe.mask, ss.shift, ss.mask
        raw_fe, raw_s = layout.fault_estimate.to_raw, layout.s.to_raw
        read_fe, read_s = (
            _value_reader(sfe, layout.fault_estimate, reject),
            _value_reader(ss, layout.s, reject),
        )
        mode_raw, mode_name, overruns_max = layout.mode_raw, layout.mode_name, layout.overruns_max

        def encode(value: ControllerStatus, alive: int) -> tuple[bytes, bool]:
            try:
                mode = mode_raw[value.mode]
            except KeyError:
                raise ValueError(f"mode {value.mode!r} is not in the DBC value table of Mode") from None
            fe, sat1 = raw_fe(value.fault_estimate)
            s, sat2 = raw_s(value.s)
            word = (
                ((alive & a_m) << a_sh)
                | ((mode & md_m) << md_sh)
                | ((fe & fe_m) << fe_sh)
                | ((s & s_m) << s_sh)
                | ((min(value.overruns, overruns_max) & ov_m) << ov_sh)
            )
            return word.to_bytes(8, "little"), sat1 or sat2

        def decode(data: bytes) -> tuple[ControllerStatus, int, int]:
            word = int.from_bytes(data, "little")
            fe = read_fe(word)
            s = read_s(word)
            mode = mode_name.get((word >> md_sh) & md_m)
            if mode is None:
                raise reject("invalid_value")
            return ControllerStatus(mode, fe, s, (word >> ov_sh) & ov_m), 0, (word >> a_sh) & a_m

        return encode, decode


_BUILT: dict[int, tuple[FrameLayout, CompiledLayout]] = {}


def compiled_layout(layout: FrameLayout) -> CompiledLayout:
    """``layout`` compiled to bit masks, built once per layout: what ``Encoder`` and ``Decoder``
    of a built-in profile pack and unpack through (``FrameLayout.pack``/``unpack`` with cantools'
    ``encode``/``decode`` are the same, slower, and stay for ``compiled=False``). Kept beside the
    layout it was built from (the built-in layouts are read once), so an id is never reused."""
    hit = _BUILT.get(id(layout))
    if hit is None or hit[0] is not layout:
        hit = _BUILT[id(layout)] = (layout, CompiledLayout(layout, _RejectError))
    return hit[1]
