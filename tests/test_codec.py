"""Frame contract of hil.links.can.codec: CRC, E2E checks, saturation, alive counters, ids, DBC."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.links.can.codec import (
    DEFAULT_DBC,
    FAULT_ESTIMATE_RANGE,
    FAULT_ESTIMATE_RESOLUTION,
    S_RANGE,
    S_RESOLUTION,
    U_RANGE,
    U_RESOLUTION,
    X_RANGE,
    X_RESOLUTION,
    Decoder,
    EncodedFrame,
    Encoder,
    e2e_crc,
)
from hil.links.can.layout import REJECT_REASONS, FrameIds, crc8_j1850
from hil.links.checks.e2e import SequenceSettings
from hil.values import MODES, ActuatorCommand, ControllerStatus, FaultTruth, PlantState

EPS = 1e-9


def roundtrip(value):
    frame = Encoder().encode(value)
    result = Decoder().decode(frame.arbitration_id, frame.data)
    assert result.ok, result.reject
    return frame, result


def in_range(limit: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=-limit, max_value=limit, allow_nan=False)


def out_of_range(limit: float, resolution: float) -> st.SearchStrategy[float]:
    beyond = st.floats(min_value=limit + resolution, allow_infinity=False, allow_nan=False)
    return st.one_of(beyond, beyond.map(lambda v: -v))


def tamper(data: bytes, index: int, value: int) -> bytes:
    out = bytearray(data)
    out[index] = value
    return bytes(out)


# ----------------------------------------------------------------------------- CRC


def test_crc8_j1850_check_value_of_123456789_is_0x4b():
    assert crc8_j1850(b"123456789") == 0x4B


def test_crc8_j1850_of_empty_data_is_init_xor_ff():
    assert crc8_j1850(b"") == 0x00
    assert crc8_j1850(b"", init=0x00) == 0xFF


def test_e2e_crc_covers_data_id_low_then_high_byte_and_bytes_1_to_7():
    frame = Encoder().encode(PlantState(1.0, 2.0))
    assert frame.data[0] == crc8_j1850(bytes([0x20, 0x01]) + frame.data[1:])
    assert frame.data[0] == e2e_crc(0x120, frame.data)


def test_every_single_bit_flip_in_all_8_bytes_is_rejected_as_bad_crc():
    frame = Encoder().encode(PlantState(12.345, -6.789))
    dec = Decoder()
    for index in range(8):
        for bit in range(8):
            corrupted = tamper(frame.data, index, frame.data[index] ^ (1 << bit))
            result = dec.decode(frame.arbitration_id, corrupted)
            assert result.reject == "bad_crc", (index, bit)
            assert result.value is None
    assert dec.stats["bad_crc"] == 64
    assert dec.stats["accepted"] == 0
    assert dec.decode(frame.arbitration_id, frame.data).ok  # the original is still fine


def test_same_payload_under_another_id_fails_crc_because_the_data_id_is_covered():
    frame = Encoder().encode(PlantState(1.0, 2.0))
    result = Decoder().decode(0x121, frame.data)
    assert result.reject == "bad_crc"


# ----------------------------------------------------------------------------- round trips


@given(x1=in_range(X_RANGE), x2=in_range(X_RANGE), safe=st.booleans())
def test_plant_state_round_trip_within_half_resolution_over_full_range(x1, x2, safe):
    frame, result = roundtrip(PlantState(x1, x2, safe))
    assert abs(result.value.x1 - x1) <= X_RESOLUTION / 2 + EPS
    assert abs(result.value.x2 - x2) <= X_RESOLUTION / 2 + EPS
    assert result.value.safe is safe
    assert frame.saturated is False
    assert result.saturated is False
    assert result.flags == (0b10 if safe else 0)


@given(
    u=in_range(U_RANGE),
    ack=st.integers(0, 15),
    cycle=st.integers(0, 10**7),
    safe=st.booleans(),
)
def test_actuator_command_round_trip_within_half_resolution_and_cycle_mod_65536(u, ack, cycle, safe):
    frame, result = roundtrip(ActuatorCommand(u, ack, cycle, safe))
    assert abs(result.value.u - u) <= U_RESOLUTION / 2 + EPS
    assert result.value.ack_alive == ack
    assert result.value.cycle == cycle % 65536
    assert result.value.safe is safe
    assert frame.saturated is False


@given(f=in_range(X_RANGE), step=st.integers(0, 2**40))
def test_fault_truth_round_trip_within_half_resolution_and_step_mod_2_24(f, step):
    _, result = roundtrip(FaultTruth(f, step))
    assert abs(result.value.f - f) <= X_RESOLUTION / 2 + EPS
    assert result.value.step == step % 2**24


@given(
    mode=st.sampled_from(MODES),
    fault_estimate=in_range(FAULT_ESTIMATE_RANGE),
    s=in_range(S_RANGE),
    overruns=st.integers(0, 10**6),
)
def test_controller_status_round_trip_and_overruns_saturate_at_65535(mode, fault_estimate, s, overruns):
    frame, result = roundtrip(ControllerStatus(mode, fault_estimate, s, overruns))
    assert result.value.mode == mode
    assert abs(result.value.fault_estimate - fault_estimate) <= FAULT_ESTIMATE_RESOLUTION / 2 + EPS
    assert abs(result.value.s - s) <= S_RESOLUTION / 2 + EPS
    assert result.value.overruns == min(overruns, 65535)
    assert frame.saturated is False


@given(x1=out_of_range(X_RANGE, X_RESOLUTION), x2=in_range(X_RANGE))
def test_plant_state_out_of_range_saturates_to_edge_with_sign_and_flag(x1, x2):
    frame, result = roundtrip(PlantState(x1, x2))
    assert result.value.x1 == math.copysign(X_RANGE, x1)
    assert abs(result.value.x2 - x2) <= X_RESOLUTION / 2 + EPS
    assert frame.saturated is True
    assert result.saturated is True
    assert result.flags & 0b1


@given(u=out_of_range(U_RANGE, U_RESOLUTION))
def test_actuator_command_out_of_range_saturates_to_edge_with_sign_and_flag(u):
    frame, result = roundtrip(ActuatorCommand(u, 0, 0))
    assert result.value.u == math.copysign(U_RANGE, u)
    assert frame.saturated is True
    assert result.saturated is True


@given(f=out_of_range(X_RANGE, X_RESOLUTION))
def test_fault_truth_out_of_range_saturates_to_edge_with_sign_and_flag(f):
    frame, result = roundtrip(FaultTruth(f, 0))
    assert result.value.f == math.copysign(X_RANGE, f)
    assert frame.saturated is True
    assert result.saturated is True


@given(
    fault_estimate=out_of_range(FAULT_ESTIMATE_RANGE, FAULT_ESTIMATE_RESOLUTION),
    s=out_of_range(S_RANGE, S_RESOLUTION),
)
def test_controller_status_out_of_range_saturates_to_edge_and_reports_it_on_the_encoder(fault_estimate, s):
    frame, result = roundtrip(ControllerStatus("RUN", fault_estimate, s, 0))
    assert result.value.fault_estimate == math.copysign(FAULT_ESTIMATE_RANGE, fault_estimate)
    assert result.value.s == math.copysign(S_RANGE, s)
    assert frame.saturated is True
    assert result.flags == 0  # ControllerStatus has no Flags field


@pytest.mark.parametrize("huge", [1e308, -1e308, 1e30, -1e30])
def test_huge_finite_values_saturate_instead_of_overflowing(huge):
    _, result = roundtrip(PlantState(huge, huge))
    assert result.value.x1 == math.copysign(X_RANGE, huge)
    _, result = roundtrip(ActuatorCommand(huge, 0, 0))
    assert result.value.u == math.copysign(U_RANGE, huge)


def test_range_constants_are_2_pow_23_minus_1_times_scale():
    assert X_RESOLUTION == 1e-5
    assert U_RESOLUTION == 1e-4
    assert abs(X_RANGE - 83.88607) < 1e-12
    assert abs(U_RANGE - 838.8607) < 1e-12
    assert abs(FAULT_ESTIMATE_RANGE - 32.767) < 1e-12
    assert abs(S_RANGE - 327.67) < 1e-12


@given(k=st.integers(-5_000_000, 5_000_000 - 1))
def test_state_resolution_1e_5_is_representable_over_plus_minus_50(k):
    a, b = k * 1e-5, (k + 1) * 1e-5
    _, ra = roundtrip(PlantState(a, b))
    assert abs(ra.value.x1 - a) <= 1e-9
    assert abs(ra.value.x2 - b) <= 1e-9
    assert ra.value.x2 - ra.value.x1 == pytest.approx(1e-5, abs=1e-9)


@given(k=st.integers(-5_000_000, 5_000_000 - 1))
def test_command_resolution_1e_4_is_representable_over_plus_minus_500(k):
    a, b = k * 1e-4, (k + 1) * 1e-4
    _, ra = roundtrip(ActuatorCommand(a, 0, 0))
    _, rb = roundtrip(ActuatorCommand(b, 0, 0))
    assert abs(ra.value.u - a) <= 1e-9
    assert rb.value.u - ra.value.u == pytest.approx(1e-4, abs=1e-9)


def test_wire_format_matches_the_dbc_as_decoded_by_plain_cantools():
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    frame = Encoder().encode(ActuatorCommand(-123.4567, 9, 70000, safe=True))
    signals = db.decode_message(0x121, frame.data)
    assert signals["U"] == pytest.approx(-123.4567, abs=1e-9)
    assert signals["AckAlive"] == 9
    assert signals["Cycle"] == 70000 - 65536
    assert signals["Flags"] == 0b10
    assert signals["Alive"] == 0
    assert frame.data[5] >> 4 == 0  # reserved bits 44-47


# ----------------------------------------------------------------------------- alive counters


def test_encoder_alive_counter_counts_0_to_15_then_wraps_per_kind():
    enc = Encoder()
    alives = [enc.encode(PlantState(0.0, 0.0)).alive for _ in range(18)]
    assert alives == [*range(16), 0, 1]
    assert enc.encode(FaultTruth(0.0, 0)).alive == 0  # independent counter


def test_alive_wrap_15_to_0_is_accepted_without_loss():
    enc, dec = Encoder(), Decoder()
    results = [
        dec.decode(f.arbitration_id, f.data) for f in (enc.encode(PlantState(0.0, 0.0)) for _ in range(40))
    ]
    assert all(r.ok and r.lost == 0 for r in results)
    assert [r.alive for r in results[14:18]] == [14, 15, 0, 1]
    assert dec.stats["accepted"] == 40
    assert dec.stats["lost"] == 0


def test_three_skipped_counters_count_three_lost_frames_within_a_window_of_4():
    enc, dec = Encoder(), Decoder(sequence=SequenceSettings(max_delta=4, sync_frames=1))
    frames = [enc.encode(PlantState(float(i), 0.0)) for i in range(6)]
    for frame in (frames[0], frames[1], frames[5]):  # 2, 3, 4 never arrive
        result = dec.decode(frame.arbitration_id, frame.data)
        assert result.ok
    assert result.lost == 3
    assert dec.stats["lost"] == 3
    assert dec.stats["accepted"] == 3


def test_skip_across_the_wrap_counts_lost_frames_mod_16():
    enc, dec = Encoder(), Decoder(sequence=SequenceSettings(max_delta=3, sync_frames=1))
    frames = [enc.encode(PlantState(0.0, 0.0)) for _ in range(18)]  # alive 0..15, 0, 1
    dec.decode(frames[14].arbitration_id, frames[14].data)  # alive 14
    result = dec.decode(frames[17].arbitration_id, frames[17].data)  # alive 1: 15, 0 lost
    assert result.ok
    assert result.lost == 2
    assert dec.stats["lost"] == 2


def test_first_frame_is_accepted_with_any_counter():
    enc = Encoder()
    for _ in range(7):
        frame = enc.encode(PlantState(0.0, 0.0))
    result = Decoder().decode(frame.arbitration_id, frame.data)
    assert result.ok
    assert result.alive == 6
    assert result.lost == 0


def test_repeated_counter_is_rejected_as_stale():
    enc, dec = Encoder(), Decoder()
    frame = enc.encode(PlantState(1.0, 2.0))
    assert dec.decode(frame.arbitration_id, frame.data).ok
    result = dec.decode(frame.arbitration_id, frame.data)  # a re-send
    assert result.reject == "stale"
    assert result.value is None
    assert result.alive == 0
    assert dec.stats["stale"] == 1
    assert dec.stats["accepted"] == 1


def test_reset_counter_accepts_a_restarted_peer_counter():
    dec = Decoder()
    first = Encoder().encode(PlantState(0.0, 0.0))
    assert dec.decode(first.arbitration_id, first.data).ok
    restarted = Encoder().encode(PlantState(0.0, 0.0))  # alive 0 again
    assert dec.decode(restarted.arbitration_id, restarted.data).reject == "stale"
    dec.reset_counter("plant_state")
    result = dec.decode(restarted.arbitration_id, restarted.data)
    assert result.ok
    assert result.lost == 0
    with pytest.raises(ValueError, match="bogus"):
        dec.reset_counter("bogus")


def test_counters_are_tracked_per_kind():
    enc, dec = Encoder(), Decoder()
    state = enc.encode(PlantState(0.0, 0.0))
    truth = enc.encode(FaultTruth(0.0, 0))
    assert state.alive == truth.alive == 0
    assert dec.decode(state.arbitration_id, state.data).ok
    assert dec.decode(truth.arbitration_id, truth.data).ok


# ----------------------------------------------------------------------------- rejections


def test_each_rejection_reason_is_counted_and_gives_no_value():
    enc, dec = Encoder(), Decoder()
    good = enc.encode(PlantState(1.0, 2.0))
    assert dec.decode(good.arbitration_id, good.data).ok

    cases = {
        "unknown_id": dec.decode(0x200, good.data),
        "wrong_length": dec.decode(good.arbitration_id, good.data[:7]),
        "bad_crc": dec.decode(good.arbitration_id, tamper(good.data, 0, good.data[0] ^ 0xFF)),
        "stale": dec.decode(good.arbitration_id, good.data),
    }
    nan = enc.encode(PlantState(float("nan"), 0.0))
    cases["non_finite"] = dec.decode(nan.arbitration_id, nan.data)
    dec.expect("plant_state", lambda state: state.x1 < 0.0)
    later = enc.encode(PlantState(1.0, 2.0))
    cases["unexpected"] = dec.decode(later.arbitration_id, later.data)
    dec.expect("plant_state", None)
    extended = dec.decode(good.arbitration_id, good.data, is_extended_id=True)

    for reason, result in cases.items():
        assert result.reject == reason
        assert result.ok is False
        assert result.value is None
    assert extended.reject == "unknown_id"
    assert cases["unknown_id"].kind is None
    assert cases["bad_crc"].kind == "plant_state"
    assert dec.stats == {
        "accepted": 1,
        "unknown_id": 2,
        "wrong_length": 1,
        "bad_crc": 1,
        "stale": 1,
        "non_finite": 1,
        "invalid_value": 0,
        "implausible": 0,
        "unexpected": 1,
        "wrong_sequence": 0,
        "sync": 0,
        "lost": 0,
    }
    assert dec.rejected_total == 7


def test_stats_has_all_keys_at_zero_from_the_start():
    dec = Decoder()
    assert dec.stats == dict.fromkeys(("accepted", *REJECT_REASONS, "lost"), 0)
    assert dec.rejected_total == 0


def test_checks_run_in_order_unknown_id_before_length_before_crc():
    dec = Decoder()
    assert dec.decode(0x7FF, b"\x00" * 3).reject == "unknown_id"
    assert dec.decode(0x120, b"\x00" * 3).reject == "wrong_length"
    assert dec.decode(0x120, b"\x00" * 9).reject == "wrong_length"
    assert dec.decode(0x120, b"\x00" * 8).reject == "bad_crc"


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize(
    "make",
    [
        lambda v: PlantState(0.0, v),
        lambda v: ActuatorCommand(v, 0, 0),
        lambda v: FaultTruth(v, 0),
        lambda v: ControllerStatus("RUN", v, 0.0, 0),
        lambda v: ControllerStatus("RUN", 0.0, v, 0),
    ],
)
def test_nan_and_inf_are_sent_as_the_reserved_marker_and_rejected_as_non_finite(bad, make):
    frame = Encoder().encode(make(bad))
    assert frame.saturated is False
    dec = Decoder()
    result = dec.decode(frame.arbitration_id, frame.data)
    assert result.reject == "non_finite"
    assert result.value is None
    assert dec.stats["non_finite"] == 1


def test_nan_marker_is_raw_minus_2_pow_23():
    frame = Encoder().encode(PlantState(float("nan"), 0.0))
    assert frame.data[2:5] == b"\x00\x00\x80"  # 0x800000 little-endian


def test_mode_outside_the_value_table_is_rejected_as_invalid_value():
    frame = Encoder().encode(ControllerStatus("RUN", 0.0, 0.0, 0))
    data = tamper(frame.data, 1, (frame.data[1] & 0x0F) | (7 << 4))
    data = tamper(data, 0, e2e_crc(0x123, data))
    dec = Decoder()
    assert dec.decode(frame.arbitration_id, data).reject == "invalid_value"
    assert dec.stats["invalid_value"] == 1


# ----------------------------------------------------------------------------- ids


def test_overridden_ids_are_used_by_encoder_and_decoder_and_unknown_to_default_decoder():
    ids = FrameIds(plant_state=0x300, actuator_command=0x301, fault_truth=0x302, controller_status=0x303)
    enc, dec, default = Encoder(ids), Decoder(ids), Decoder()
    values = [
        PlantState(1.5, -2.5),
        ActuatorCommand(3.25, 4, 5),
        FaultTruth(0.5, 6),
        ControllerStatus("SAFE", 0.1, 0.2, 3),
    ]
    for value, expected_id in zip(values, (0x300, 0x301, 0x302, 0x303)):
        frame = enc.encode(value)
        assert frame.arbitration_id == expected_id
        result = dec.decode(frame.arbitration_id, frame.data)
        assert result.ok
        assert type(result.value) is type(value)
        assert default.decode(frame.arbitration_id, frame.data).reject == "unknown_id"
    assert dec.stats["accepted"] == 4
    assert default.stats["unknown_id"] == 4


def test_overridden_ids_with_swapped_defaults_look_messages_up_by_name():
    ids = FrameIds(plant_state=0x121, actuator_command=0x120)
    frame = Encoder(ids).encode(PlantState(7.0, 8.0))
    assert frame.arbitration_id == 0x121
    result = Decoder(ids).decode(frame.arbitration_id, frame.data)
    assert result.kind == "plant_state"
    assert result.value.x1 == pytest.approx(7.0)


def test_peer_with_other_id_assignment_sees_crc_errors_not_misread_values():
    swapped = FrameIds(plant_state=0x121, actuator_command=0x120)
    frame = Encoder(swapped).encode(PlantState(7.0, 8.0))
    dec = Decoder()  # thinks 0x121 is ActuatorCommand
    assert dec.decode(frame.arbitration_id, frame.data).reject == "bad_crc"
    assert dec.stats["accepted"] == 0 and dec.stats["bad_crc"] == 1


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"plant_state": 0x800}, "0x800"),
        ({"controller_status": -1}, "controller_status"),
        ({"fault_truth": 0x120}, "0x120"),
        ({"actuator_command": 0x123}, "0x123"),
    ],
)
def test_invalid_or_duplicate_ids_raise_value_error_naming_the_value(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        FrameIds(**kwargs)


# ----------------------------------------------------------------------------- DBC and python-can


def test_dbc_loads_strict_with_exactly_four_8_byte_standard_frames():
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    assert sorted((m.name, m.frame_id) for m in db.messages) == [
        ("ActuatorCommand", 0x121),
        ("ControllerStatus", 0x123),
        ("FaultTruth", 0x122),
        ("PlantState", 0x120),
    ]
    for message in db.messages:
        assert message.length == 8
        assert message.is_extended_frame is False
        assert message.comment
        assert all(s.byte_order == "little_endian" for s in message.signals)
    mode = db.get_message_by_name("ControllerStatus").get_signal_by_name("Mode")
    assert {int(k): str(v) for k, v in mode.choices.items()} == {0: "INIT", 1: "RUN", 2: "SAFE", 3: "STOPPED"}
    assert "logs" in db.get_message_by_name("PlantState").comment
    assert "evaluation only" in db.get_message_by_name("FaultTruth").comment


def test_dbc_min_max_of_value_signals_exclude_the_nan_marker():
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    expected = {
        ("PlantState", "X1"): X_RANGE,
        ("PlantState", "X2"): X_RANGE,
        ("ActuatorCommand", "U"): U_RANGE,
        ("FaultTruth", "F"): X_RANGE,
        ("ControllerStatus", "FaultEstimate"): FAULT_ESTIMATE_RANGE,
        ("ControllerStatus", "S"): S_RANGE,
    }
    for (message, signal), limit in expected.items():
        sig = db.get_message_by_name(message).get_signal_by_name(signal)
        assert sig.maximum == pytest.approx(limit, abs=1e-12)
        assert sig.minimum == pytest.approx(-limit, abs=1e-12)


def test_to_message_gives_standard_id_dlc_8_python_can_message():
    frame = Encoder().encode(PlantState(1.0, 2.0))
    msg = frame.to_message(timestamp=12.5)
    assert isinstance(msg, can.Message)
    assert msg.arbitration_id == 0x120
    assert msg.is_extended_id is False
    assert msg.dlc == 8
    assert bytes(msg.data) == frame.data
    assert msg.timestamp == 12.5
    assert Decoder().decode_message(msg).value.x2 == pytest.approx(2.0)


def test_encoded_frame_is_8_bytes_and_rejects_unknown_value_types():
    frame = Encoder().encode(FaultTruth(0.25, 3))
    assert isinstance(frame, EncodedFrame)
    assert isinstance(frame.data, bytes)
    assert len(frame.data) == 8
    with pytest.raises(TypeError):
        Encoder().encode(1.0)  # type: ignore[arg-type]


def test_value_dataclasses_validate_mode_and_ack_alive():
    with pytest.raises(ValueError, match="FOO"):
        ControllerStatus("FOO", 0.0, 0.0, 0)
    with pytest.raises(ValueError, match="16"):
        ActuatorCommand(0.0, 16, 0)
