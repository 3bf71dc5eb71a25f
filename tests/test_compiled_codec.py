"""The compiled codec (``hil.links.can.compiled``) is bit for bit cantools.

For each built-in layout (crc8, crc16) and each message: 100,000 random raw values per signal
(every signal of a frame random at once, over its full range, the not-a-number marker and the
range ends mixed in) packed and unpacked by the compiled form and by cantools'
``encode_message``/``decode_message``, raw and scaled; the encoder on physical values
(saturating, NaN, inf) through the compiled path and the cantools path; and the decoder on a
corpus of frames (random bytes, flipped bits, wrong lengths, unknown ids, counters out of
order, implausible and unexpected values) through both, result by result: every reason of
``REJECT_REASONS`` occurs and comes out the same.
"""

from __future__ import annotations

import math
import random

import cantools
import numpy as np
import pytest

from hil.links.can.codec import CRC16_DBC, DEFAULT_DBC, Decoder, Encoder, frame_layout
from hil.links.can.compiled import CompiledLayout, compiled_layout
from hil.links.can.layout import REJECT_REASONS
from hil.links.checks.e2e import SequenceSettings
from hil.links.checks.plausibility import PlausibilitySettings
from hil.values import KINDS, MODES, ActuatorCommand, ControllerStatus, FaultTruth, PlantState

PER_SIGNAL = 100_000
DBCS = {"crc8": DEFAULT_DBC, "crc16": CRC16_DBC}
MESSAGES = [(profile, kind) for profile in DBCS for kind in KINDS]


def _random_raws(signal, rng: np.random.Generator, n: int) -> list[int]:
    """``n`` raw values over the signal's whole range, its ends and (signed) the NaN marker among them."""
    lo, hi = (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1) if signal.is_signed else (0, (1 << signal.length) - 1)
    values = rng.integers(lo, hi, size=n, endpoint=True).tolist()
    ends = [lo, hi, lo + 1, hi - 1, 0, -1 if signal.is_signed else 1]
    values[: len(ends)] = ends
    values[len(ends) : len(ends) + 64] = [lo] * 64  # the NaN marker of a signed value signal, often
    return values


@pytest.mark.parametrize(("profile", "kind"), MESSAGES, ids=[f"{p}-{k}" for p, k in MESSAGES])
def test_raw_pack_unpack_equals_cantools(profile: str, kind: str) -> None:
    """100,000 random raw values per signal: compiled pack == cantools encode (scaling=False),
    compiled unpack == cantools decode, raw and scaled, on the same bytes."""
    db = cantools.database.load_file(str(DBCS[profile]), strict=True)
    layout = frame_layout(DBCS[profile])
    message = layout.messages[kind]
    compiled = compiled_layout(layout).messages[kind]
    rng = np.random.default_rng(20 + len(profile) + KINDS.index(kind))
    columns = {s.name: _random_raws(s, rng, PER_SIGNAL) for s in message.signals}
    for col in columns.values():
        rng.shuffle(col[: 2048])  # the special values spread among the first frames, not lined up
    names = list(columns)
    encode, decode = db.encode_message, db.decode_message
    for i in range(PER_SIGNAL):
        raw = {name: columns[name][i] for name in names}
        data = encode(message.name, raw, scaling=False, strict=False)
        assert compiled.pack(raw) == data, (raw, data.hex())
        assert compiled.unpack(data) == decode(message.frame_id, data, decode_choices=False, scaling=False)
        scaled = decode(message.frame_id, data, decode_choices=False, scaling=True)
        mine = compiled.unpack(data, scaling=True)
        assert all(mine[n] == scaled[n] and type(mine[n]) is type(scaled[n]) for n in names), (raw, mine, scaled)


@pytest.mark.parametrize("profile", DBCS)
def test_scaled_encode_equals_cantools(profile: str) -> None:
    """The codec's own rounding (``ValueSignal.to_raw``) gives cantools' raw value for every
    physical value a frame can carry: cantools ``encode_message(scaling=True)`` of the decoded
    physical values is the frame again."""
    db = cantools.database.load_file(str(DBCS[profile]), strict=True)
    layout = frame_layout(DBCS[profile])
    value_signals = {s.name: s for s in (layout.x1, layout.x2, layout.u, layout.f, layout.fault_estimate, layout.s)}
    rng = np.random.default_rng(7)
    for kind in KINDS:
        message, compiled = layout.messages[kind], compiled_layout(layout).messages[kind]
        n = 10_000
        columns = {s.name: _random_raws(s, rng, n) for s in message.signals}
        for i in range(n):
            raw = {name: col[i] for name, col in columns.items()}
            if any(raw[name] == sig.nan_raw for name, sig in value_signals.items() if name in raw):
                continue  # the NaN marker has no physical value
            physical = compiled.unpack(compiled.pack(raw), scaling=True)
            assert db.encode_message(message.name, physical, scaling=True, strict=False) == compiled.pack(raw)
            for name, sig in value_signals.items():
                if name in raw:
                    assert sig.to_raw(physical[name]) == (raw[name], False)


def _values(kind: str, rng: random.Random, limit: float, n: int) -> list:
    """Physical values of ``kind``: in range, saturating, NaN, +-inf, huge; random counters."""
    special = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e300, -1e300, limit, -limit, limit * 1.0001, -limit * 1.5]

    def num() -> float:
        r = rng.random()
        if r < 0.1:
            return rng.choice(special)
        if r < 0.2:
            return rng.uniform(-2 * limit, 2 * limit)
        return rng.uniform(-limit, limit)

    out = []
    for _ in range(n):
        if kind == "plant_state":
            out.append(PlantState(num(), num(), rng.random() < 0.3))
        elif kind == "actuator_command":
            out.append(ActuatorCommand(num(), rng.randrange(16), rng.randrange(1 << 20), rng.random() < 0.3))
        elif kind == "fault_truth":
            out.append(FaultTruth(num(), rng.randrange(1 << 26)))
        else:
            out.append(ControllerStatus(rng.choice(MODES), num(), num() * 10, rng.randrange(70_000)))
    return out


@pytest.mark.parametrize("profile", DBCS)
def test_encoder_compiled_equals_cantools_path(profile: str) -> None:
    """Encoder(compiled=True) and Encoder(compiled=False): the same frames, counters, saturation."""
    layout = frame_layout(DBCS[profile])
    limits = {"plant_state": layout.x1.limit, "actuator_command": layout.u.limit,
              "fault_truth": layout.f.limit, "controller_status": layout.fault_estimate.limit}  # fmt: skip
    rng = random.Random(5)
    fast, slow = Encoder(dbc_path=DBCS[profile]), Encoder(dbc_path=DBCS[profile], compiled=False)
    assert fast._fast is not None and slow._fast is None
    for kind in KINDS:
        for value in _values(kind, rng, limits[kind], 10_000):
            assert fast.encode(value) == slow.encode(value), value
    bogus = ControllerStatus("RUN", 0.0, 0.0, 0)
    object.__setattr__(bogus, "mode", "BOGUS")  # past ControllerStatus's own check: the encoder's
    with pytest.raises(ValueError, match="not in the DBC value table") as a:
        fast.encode(bogus)
    with pytest.raises(ValueError, match="not in the DBC value table") as b:
        slow.encode(bogus)
    assert str(a.value) == str(b.value)
    assert fast.encode(PlantState(0.0, 0.0)) == slow.encode(PlantState(0.0, 0.0))  # counters still in step


def _corpus(profile: str, rng: random.Random) -> list[tuple[int, bytes, bool, float]]:
    """Frames for the decoder: valid ones in and out of order, copies, flipped bits, random
    bytes with and without a valid CRC, wrong lengths, unknown and extended ids."""
    layout = frame_layout(DBCS[profile])
    enc = Encoder(dbc_path=DBCS[profile])
    limits = {"plant_state": 60.0, "actuator_command": 600.0, "fault_truth": 40.0, "controller_status": 20.0}
    valid = {kind: [enc.encode(v) for v in _values(kind, rng, limits[kind], 1500)] for kind in KINDS}
    frames: list[tuple[int, bytes, bool, float]] = []
    t = 0.0
    for i in range(6000):
        t += 0.01
        kind = rng.choice(KINDS)
        frame = valid[kind][i % len(valid[kind])]
        data, can_id, ext = frame.data, frame.arbitration_id, False
        r = rng.random()
        if r < 0.30:
            pass  # valid, in order mostly
        elif r < 0.40:
            frame = rng.choice(valid[kind])  # out of order, or a repeat
            data = frame.data
        elif r < 0.55:
            bit = rng.randrange(64)
            data = bytes(b ^ (1 << (bit % 8)) if j == bit // 8 else b for j, b in enumerate(data))
        elif r < 0.70:
            data = rng.randbytes(8)
        elif r < 0.85:  # random payload with a valid CRC: reaches the value checks
            crc = layout.crc_of(kind)
            data = crc.stamp(layout.messages[kind].frame_id, rng.randbytes(8))
        elif r < 0.90:
            data = rng.randbytes(rng.choice((0, 1, 5, 7, 9, 12)))
        elif r < 0.95:
            can_id = rng.choice((0x100, 0x7FF, 0x124, can_id))
            ext = rng.random() < 0.5
        else:
            data = frame.data  # a copy right away: stale once accepted
            frames.append((can_id, data, ext, t))
        frames.append((can_id, data, ext, t))
    return frames


@pytest.mark.parametrize("profile", DBCS)
def test_decoder_rejects_equal_cantools_path(profile: str) -> None:
    """Every frame of the corpus: the same DecodeResult (value, alive, flags, lost, reject,
    status, detail) from Decoder(compiled=True) and Decoder(compiled=False), and the same
    counts; each reason of REJECT_REASONS is among them."""
    rng = random.Random(11 + len(profile))
    plaus = PlausibilitySettings(x1=(-40.0, 40.0), x2=(-40.0, 40.0), u=(-400.0, 400.0), dx1_rate=500.0)
    seqs = {"plant_state": SequenceSettings(max_delta=3, sync_frames=2), "actuator_command": SequenceSettings(sync_frames=2)}
    decoders = [
        Decoder(dbc_path=DBCS[profile], sequence=seqs, plausibility=plaus, compiled=compiled)
        for compiled in (True, False)
    ]
    assert decoders[0]._fast is not None and decoders[1]._fast is None
    for d in decoders:
        d.expect("fault_truth", lambda v: v.step % 7 != 0)
    for can_id, data, ext, now in _corpus(profile, rng):
        fast, slow = (d.decode(can_id, data, ext, now) for d in decoders)
        assert fast == slow, (hex(can_id), data.hex(), fast, slow)
    assert decoders[0].stats == decoders[1].stats
    missing = [reason for reason in REJECT_REASONS if decoders[0].stats[reason] == 0]
    assert not missing, f"the corpus never gave {missing}: {decoders[0].stats}"


def test_user_dbc_and_non_intel_layouts_stay_on_cantools(tmp_path) -> None:
    """A layout with a Motorola signal is not compiled (one line why); a user DBC's layout has no
    compiled form at all, so its Encoder and Decoder use cantools."""
    text = DEFAULT_DBC.read_text().replace(" SG_ X2 : 40|24@1-", " SG_ X2 : 47|24@0-")
    db = cantools.database.load_string(text, strict=False)
    layout = frame_layout(DEFAULT_DBC)
    with pytest.raises(ValueError, match="only Intel"):
        from hil.links.can.compiled import CompiledMessage

        CompiledMessage(db.get_message_by_name("PlantState"))
    assert isinstance(compiled_layout(layout), CompiledLayout) and compiled_layout(layout) is compiled_layout(frame_layout(DEFAULT_DBC))
    from hil.links.can.dbcmap import UserLayout

    assert not hasattr(UserLayout, "compiled")  # the Encoder/Decoder's getattr(..., None): cantools
