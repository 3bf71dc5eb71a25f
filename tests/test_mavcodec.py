"""hil.links.mavlink.codec: the MAVLink 2 mapping of hil values, framing, rejects and signing."""

from __future__ import annotations

import hashlib
import math
import random
import struct
import warnings
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from hil.links.checks.plausibility import PlausibilitySettings
from hil.links.mavlink.codec import (
    X1_LIMIT,
    MavlinkCodec,
    MavlinkSettings,
    SigningKeyWarning,
    load_signing_key,
    passphrase_to_key,
    round_command,
    round_state,
)
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, PlantState

TS = 0.01
KEY = bytes(range(32))


def pair(s: MavlinkSettings | None = None, **kw) -> tuple[MavlinkCodec, MavlinkCodec]:
    s = s or MavlinkSettings()
    return MavlinkCodec(s, "plant", TS, **kw), MavlinkCodec(s, "controller", TS, **kw)


def joined(packets: list[tuple[str, bytes]]) -> bytes:
    return b"".join(data for _, data in packets)


def accepted(decoded):
    return [d for d in decoded if d.ok]


# --------------------------------------------------------------------------- mappings


def test_plant_state_round_trip_gives_values_index_and_safe_flag():
    plant, ctrl = pair()
    out = ctrl.feed(joined(plant.encode(PlantState(0.5, -1.25, safe=True), index=42)))
    assert len(out) == 1
    d = out[0]
    assert (d.kind, d.msgid, d.index, d.alive, d.sysid, d.compid) == ("plant_state", 115, 42, 42 % 16, 1, 1)
    assert d.value.safe is True
    assert abs(d.value.x1 - 0.5) < 1e-6 and d.value.x2 == -1.25
    assert d.message.time_usec == 42 * 10_000
    assert d.message.attitude_quaternion[2:] == [0.0, 0.0]
    assert d.message.ind_airspeed == 1  # the safe flag, 1 cm/s


def test_plant_state_index_counts_up_from_zero_without_one():
    plant, ctrl = pair()
    data = b"".join(joined(plant.encode(PlantState(0.1 * i, 0.0))) for i in range(5))
    assert [d.index for d in ctrl.feed(data)] == [0, 1, 2, 3, 4]


def test_actuator_command_round_trip_acks_the_state_it_answers():
    plant, ctrl = pair(lockstep=True)
    ctrl.feed(joined(plant.encode(PlantState(0.0, 0.0), index=37)))  # 37 mod 16 = 5
    out = plant.feed(joined(ctrl.encode(ActuatorCommand(12.5, 5, 1234))))
    (d,) = out
    assert (d.kind, d.msgid, d.index, d.sysid, d.compid) == ("actuator_command", 93, 37, 1, 191)
    assert d.value == ActuatorCommand(12.5, 5, 1234, safe=False)
    assert d.message.time_usec == 370_000
    assert d.message.controls[0] == 0.125 and d.message.controls[15] == 1234.0
    assert d.lockstep and d.message.flags == 1 and not d.saturated
    assert d.message.mode == mavlink.MAV_MODE_FLAG_HIL_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_safe_command_is_not_armed_and_decodes_safe():
    plant, ctrl = pair()
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(-12.5, 2, 9, safe=True), index=2)))
    assert d.value == ActuatorCommand(-12.5, 2, 9, safe=True)
    assert d.message.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0
    assert not d.lockstep


def test_command_beyond_u_scale_saturates_at_plus_minus_one_and_is_flagged():
    plant, ctrl = pair()
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(250.0, 0, 0), index=0)))
    assert d.value.u == 100.0 and d.saturated and d.message.flags & 2
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(-1e9, 0, 1), index=0)))
    assert d.value.u == -100.0 and d.saturated
    assert ctrl.stats["saturated"] == 2


def test_u_scale_setting_scales_controls0():
    plant, ctrl = pair(MavlinkSettings(u_scale=10.0))
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(2.5, 0, 0), index=0)))
    assert d.message.controls[0] == 0.25 and d.value.u == 2.5


def test_cycle_is_exact_up_to_2_pow_24_and_wraps_there():
    plant, ctrl = pair()
    for cycle, expect in ((0, 0), (65535, 65535), (2**24 - 1, 2**24 - 1), (2**24 + 3, 3)):
        (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(0.0, 0, cycle), index=0)))
        assert d.value.cycle == expect


def test_controller_status_is_fhat_s_and_heartbeat_with_mode_in_system_status():
    plant, ctrl = pair()
    ctrl.encode(ActuatorCommand(0.0, 3, 0), index=19)
    expected_status = {
        "INIT": mavlink.MAV_STATE_STANDBY,
        "RUN": mavlink.MAV_STATE_ACTIVE,
        "SAFE": mavlink.MAV_STATE_CRITICAL,
        "STOPPED": mavlink.MAV_STATE_POWEROFF,
    }
    for mode, system_status in expected_status.items():
        packets = ctrl.encode(ControllerStatus(mode, 0.25, -0.5, 17))
        assert [k for k, _ in packets] == ["named_value", "named_value", "controller_status"]
        out = plant.feed(joined(packets))
        assert [d.kind for d in out] == ["named_value", "named_value", "controller_status"]
        assert [d.index for d in out[:2]] == [19, 19]  # time_boot_ms of the last command's state
        hb = out[2]
        assert hb.value == ControllerStatus(mode, 0.25, -0.5, 17)
        assert hb.message.system_status == system_status
        assert hb.message.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.message.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        assert hb.message.custom_mode == 17


def test_plain_controller_heartbeat_is_no_status():
    plant, ctrl = pair()
    ctrl.encode(ControllerStatus("SAFE", 0.0, 0.0, 0))
    (d,) = plant.feed(joined(ctrl.heartbeat()))
    assert (d.kind, d.value, d.message.system_status) == ("heartbeat", None, mavlink.MAV_STATE_CRITICAL)


def test_fault_truth_round_trip_step_from_time_boot_ms():
    plant, ctrl = pair()
    (d,) = ctrl.feed(joined(plant.encode(FaultTruth(0.75, 123456))))
    assert (d.kind, d.index, d.value) == ("fault_truth", 123456, FaultTruth(0.75, 123456))
    assert d.message.time_boot_ms == 1_234_560 and d.message.name == "f_true"


def test_telemetry_attitude_carries_roll_rollspeed_and_ms():
    plant, ctrl = pair()
    plant.encode(PlantState(0.3, 2.0), index=250)
    (d,) = ctrl.feed(joined(plant.telemetry(PlantState(0.3, 2.0))))
    assert (d.kind, d.msgid, d.index) == ("attitude", 30, 250)
    assert d.message.time_boot_ms == 2500
    assert d.message.roll == pytest.approx(0.3, abs=1e-7) and d.message.rollspeed == 2.0


def test_vehicle_heartbeat_standby_then_armed_active_then_critical_while_safe():
    plant, ctrl = pair()
    (hb,) = ctrl.feed(joined(plant.heartbeat()))
    m = hb.message
    assert (m.type, m.autopilot) == (mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC)
    assert (m.base_mode, m.system_status) == (mavlink.MAV_MODE_FLAG_HIL_ENABLED, mavlink.MAV_STATE_STANDBY)
    plant.encode(PlantState(0.0, 0.0))
    (hb,) = ctrl.feed(joined(plant.heartbeat()))
    assert hb.message.base_mode == mavlink.MAV_MODE_FLAG_HIL_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.message.system_status == mavlink.MAV_STATE_ACTIVE
    plant.encode(PlantState(0.0, 0.0, safe=True))
    (hb,) = ctrl.feed(joined(plant.heartbeat()))
    assert hb.message.system_status == mavlink.MAV_STATE_CRITICAL


def test_x1_beyond_limit_is_clipped_and_flagged():
    plant, ctrl = pair()
    (d,) = ctrl.feed(joined(plant.encode(PlantState(10.0, 0.0), index=0)))
    assert abs(d.value.x1 - X1_LIMIT) < 1e-6 and d.saturated and plant.stats["saturated"] == 1


@settings(max_examples=300, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-1e3, 1e3))
def test_x1_comes_back_within_1e_6_and_x2_as_float32(x1, x2):
    plant, ctrl = pair()
    (d,) = ctrl.feed(joined(plant.encode(PlantState(x1, x2), index=1)))
    assert abs(d.value.x1 - x1) <= 1e-6
    assert d.value.x2 == struct.unpack("<f", struct.pack("<f", x2))[0]


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-2 * X1_LIMIT, 2 * X1_LIMIT, allow_nan=False),
    st.floats(-1e30, 1e30, allow_nan=False),
    st.floats(-1e4, 1e4, allow_nan=False),
)
def test_round_state_and_round_command_equal_decode_of_encode_bit_for_bit(x1, x2, u):
    plant, ctrl = pair()
    (s,) = ctrl.feed(joined(plant.encode(PlantState(x1, x2), index=3)))
    assert (s.value.x1, s.value.x2) == round_state(x1, x2)
    (c,) = plant.feed(joined(ctrl.encode(ActuatorCommand(u, 3, 0), index=3)))
    assert c.value.u == round_command(u, 100.0)


def _max_errors() -> dict[str, float]:
    n = 20001
    grid = [i / (n - 1) * 2 - 1 for i in range(n)]  # -1 .. 1
    return {
        "x1<=1": max(abs(round_state(g, 0.0)[0] - g) for g in grid),
        "x1<=3": max(abs(round_state(3 * g, 0.0)[0] - 3 * g) for g in grid),
        "x2<=10": max(abs(round_state(0.0, 10 * g)[1] - 10 * g) for g in grid),
        "u<=100": max(abs(round_command(100 * g) - 100 * g) for g in grid),
    }


def test_precision_table_figures():
    """The figures of the module docstring's precision table (upper bounds, rounded up)."""
    err = _max_errors()
    assert err["x1<=1"] <= 5.2e-8
    assert err["x1<=3"] <= 8.4e-8
    assert err["x2<=10"] <= 4.8e-7
    assert err["u<=100"] <= 3.0e-6


# --------------------------------------------------------------------------- framing


def _three_packets() -> tuple[bytes, MavlinkCodec]:
    plant, _ = pair()
    data = joined(plant.encode(PlantState(0.1, 0.2), index=1))
    data += joined(plant.encode(FaultTruth(0.5, 1)))
    data += joined(plant.heartbeat())
    return data, plant


def test_three_packets_split_at_every_offset_decode_the_same():
    data, _ = _three_packets()
    for cut in range(len(data) + 1):
        _, ctrl = pair()
        out = ctrl.feed(data[:cut]) + ctrl.feed(data[cut:])
        assert [d.kind for d in out] == ["plant_state", "fault_truth", "heartbeat"], cut
        assert all(d.ok for d in out)
        assert ctrl.stats["accepted"] == 3


def test_three_packets_byte_by_byte():
    data, _ = _three_packets()
    _, ctrl = pair()
    out = [d for b in data for d in ctrl.feed(bytes((b,)))]
    assert [d.kind for d in out] == ["plant_state", "fault_truth", "heartbeat"]


def test_random_bytes_never_raise_accept_nothing_and_are_counted():
    rng = random.Random(1234)
    _, ctrl = pair()
    out = []
    data = bytes(rng.getrandbits(8) for _ in range(10_000))
    for i in range(0, len(data), 97):
        out += ctrl.feed(data[i : i + 97])
    assert [d for d in out if d.value is not None] == []
    assert ctrl.stats["accepted"] == 0
    rejected = sum(v for k, v in ctrl.stats.items() if k not in ("accepted", "saturated"))
    assert rejected > 0
    assert sum(len(d.raw) for d in out) <= 10_000


def test_random_datagrams_never_raise_and_garbage_is_one_reject_per_run():
    rng = random.Random(99)
    _, ctrl = pair()
    for _ in range(200):
        ctrl.feed(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))), datagram=True)
    assert ctrl.stats["accepted"] == 0
    assert 1 <= sum(ctrl.stats[k] for k in ("garbage", "truncated", "bad_crc")) <= 200


def test_garbage_between_packets_is_one_reject_and_both_packets_survive():
    plant, ctrl = pair()
    a = joined(plant.encode(PlantState(0.1, 0.0)))
    b = joined(plant.encode(PlantState(0.2, 0.0)))
    out = ctrl.feed(a + b"\x00\x11\x22hello" + b)
    assert [d.kind for d in out] == ["plant_state", "garbage", "plant_state"]
    assert out[1].reject == "garbage" and out[1].raw == b"\x00\x11\x22hello"
    assert ctrl.stats["garbage"] == 1 and ctrl.stats["accepted"] == 2


def test_flipped_payload_byte_is_one_bad_crc():
    plant, ctrl = pair()
    good = joined(plant.encode(PlantState(0.1, 0.0)))
    bad = bytearray(joined(plant.encode(PlantState(0.2, 0.0))))
    bad[12] ^= 0x01
    out = ctrl.feed(good + bytes(bad) + good)
    assert ctrl.stats["bad_crc"] == 1
    assert ctrl.stats["accepted"] == 2
    assert [d.reject for d in out] == [None, "bad_crc", None]


def test_truncated_packet_followed_by_a_good_one_is_truncated_and_the_good_one_survives():
    plant, ctrl = pair()
    first = joined(plant.encode(PlantState(0.1, 0.0)))
    second = joined(plant.encode(PlantState(0.2, 0.0)))
    out = ctrl.feed(first[:20] + second)
    assert [(d.kind, d.reject) for d in out] == [("garbage", "truncated"), ("plant_state", None)]
    assert ctrl.stats["truncated"] == 1


def test_datagram_ending_inside_a_packet_is_truncated_at_once():
    plant, ctrl = pair()
    data = joined(plant.encode(PlantState(0.1, 0.0)))
    out = ctrl.feed(data[:-5], datagram=True)
    assert [d.reject for d in out] == ["truncated"]
    assert ctrl.feed(data, datagram=True)[0].ok  # nothing left over spoils the next datagram


def test_mavlink1_packet_is_refused_and_counted():
    _, ctrl = pair()
    msg = mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 4, 3)
    v1 = msg.pack(mavlink.MAVLink(None, 1, 1), force_mavlink1=True)
    assert v1[0] == 0xFE
    out = ctrl.feed(v1)
    assert [(d.name, d.reject) for d in out] == [("HEARTBEAT", "mavlink1")]
    assert ctrl.stats["mavlink1"] == 1 and ctrl.stats["accepted"] == 0


def test_other_system_and_other_component_are_ignored_and_counted():
    _, ctrl = pair()
    stranger = MavlinkCodec(MavlinkSettings(vehicle_sysid=7), "plant", TS)
    camera = MavlinkCodec(MavlinkSettings(vehicle_compid=100), "plant", TS)
    out = ctrl.feed(joined(stranger.encode(PlantState(0.0, 0.0))) + joined(camera.heartbeat()))
    assert [d.reject for d in out] == ["other_system", "other_component"]
    assert (out[0].sysid, out[1].compid) == (7, 100)
    assert ctrl.stats["other_system"] == 1 and ctrl.stats["other_component"] == 1


def test_own_echo_is_not_taken_for_the_peer():
    plant, _ = pair()
    out = plant.feed(joined(plant.encode(PlantState(0.0, 0.0))))
    assert [d.reject for d in out] == ["other_component"]


def test_nan_state_and_command_are_refused_not_finite():
    plant, ctrl = pair()
    out = ctrl.feed(
        joined(plant.encode(PlantState(math.nan, 0.0))) + joined(plant.encode(PlantState(0.0, math.inf)))
    )
    assert [d.reject for d in out] == ["not_finite", "not_finite"]
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(math.nan, 0, 0), index=0)))
    assert (d.kind, d.reject) == ("actuator_command", "not_finite")


def test_limits_of_plausibility_give_out_of_range():
    plant, ctrl = pair(plausibility=PlausibilitySettings(x1=(-1.0, 1.0), u=(-10.0, 10.0)))
    (d,) = ctrl.feed(joined(plant.encode(PlantState(1.5, 0.0))))
    assert d.reject == "out_of_range"
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(20.0, 0, 0), index=0)))
    assert d.reject == "out_of_range"
    (d,) = plant.feed(joined(ctrl.encode(ActuatorCommand(20.0, 0, 0, safe=True), index=0)))
    assert d.ok  # a safe command asks for the plant's own u: exempt, as on CAN


def test_peer_with_another_ts_is_refused_invalid_value():
    plant = MavlinkCodec(MavlinkSettings(), "plant", 0.003)
    ctrl = MavlinkCodec(MavlinkSettings(), "controller", 0.01)
    (d,) = ctrl.feed(joined(plant.encode(PlantState(0.0, 0.0), index=7)))  # 21000 us
    assert d.reject == "invalid_value"


def test_packets_are_valid_mavlink2_for_pymavlinks_own_parser():
    plant, ctrl = pair()
    packets = (
        plant.encode(PlantState(0.4, 1.0), index=5)
        + plant.telemetry(PlantState(0.4, 1.0))
        + plant.heartbeat()
        + ctrl.encode(ActuatorCommand(5.0, 5, 3), index=5)
        + ctrl.encode(ControllerStatus("RUN", 0.1, 0.2, 0))
    )
    other = mavlink.MAVLink(None, 255, 190)
    msgs = other.parse_buffer(joined(packets))
    assert [m.get_type() for m in msgs] == [
        "HIL_STATE_QUATERNION", "ATTITUDE", "HEARTBEAT", "HIL_ACTUATOR_CONTROLS",
        "NAMED_VALUE_FLOAT", "NAMED_VALUE_FLOAT", "HEARTBEAT",
    ]  # fmt: skip
    assert all(data[0] == 0xFD for _, data in packets)
    assert [(m.get_srcSystem(), m.get_srcComponent()) for m in msgs] == [(1, 1)] * 3 + [(1, 191)] * 4
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 0, 1, 2, 3]
    assert other.total_receive_errors == 0
    q = msgs[0].attitude_quaternion
    assert 2 * math.atan2(q[1], q[0]) == pytest.approx(0.4, abs=1e-6)


# --------------------------------------------------------------------------- signing


def test_signed_to_signed_with_the_same_key_is_accepted():
    plant, ctrl = pair(MavlinkSettings(signing_key=KEY))
    data = b"".join(joined(plant.encode(PlantState(0.1 * i, 0.0))) for i in range(10))
    assert all(data_[2] & 1 for _, data_ in plant.encode(FaultTruth(0.0, 0)))
    out = ctrl.feed(data)
    assert [d.ok for d in out] == [True] * 10 and all(d.signed for d in out)
    out = plant.feed(joined(ctrl.encode(ActuatorCommand(12.5, 9, 9))))
    assert out[0].ok and out[0].value.u == 12.5


def test_wrong_key_is_bad_signature_for_every_packet():
    plant = MavlinkCodec(MavlinkSettings(signing_key=bytes(32)), "plant", TS)
    ctrl = MavlinkCodec(MavlinkSettings(signing_key=KEY), "controller", TS)
    out = ctrl.feed(b"".join(joined(plant.encode(PlantState(0.0, 0.0))) for _ in range(10)))
    assert [d.reject for d in out] == ["bad_signature"] * 10
    assert ctrl.stats["bad_signature"] == 10 and ctrl.stats["accepted"] == 0


def test_unsigned_packets_are_refused_when_signing():
    plant = MavlinkCodec(MavlinkSettings(), "plant", TS)
    ctrl = MavlinkCodec(MavlinkSettings(signing_key=KEY), "controller", TS)
    out = ctrl.feed(b"".join(joined(plant.encode(PlantState(0.0, 0.0))) for _ in range(10)))
    assert [d.reject for d in out] == ["unsigned"] * 10


def test_byte_identical_resend_of_a_signed_packet_is_replayed_but_a_fresh_encode_passes():
    plant, ctrl = pair(MavlinkSettings(signing_key=KEY))
    state = PlantState(0.2, 0.0)
    first = joined(plant.encode(state, index=4))
    again = joined(plant.encode(state, index=4))
    out = ctrl.feed(first + first + again)
    assert [(d.reject, d.index) for d in out] == [(None, 4), ("replayed", None), (None, 4)]


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream():
    plant, ctrl = pair(MavlinkSettings(signing_key=KEY))
    forged = bytearray(joined(plant.encode(PlantState(0.0, 0.0))))
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # far future; the signature no longer fits
    genuine = joined(plant.encode(PlantState(0.0, 0.0)))
    out = ctrl.feed(bytes(forged) + genuine)
    assert [d.reject for d in out] == ["bad_signature", None]


def test_passphrase_key_is_sha256_of_the_ascii_passphrase(tmp_path: Path):
    f = tmp_path / "key"
    f.write_text("  correct horse battery staple\n")
    f.chmod(0o600)
    assert load_signing_key(f) == hashlib.sha256(b"correct horse battery staple").digest()
    assert passphrase_to_key("abc") == hashlib.sha256(b"abc").digest()


def test_32_raw_bytes_are_the_key_itself(tmp_path: Path):
    f = tmp_path / "key.bin"
    f.write_bytes(KEY)
    f.chmod(0o600)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_signing_key(f) == KEY


def test_group_readable_key_file_warns_naming_file_and_chmod(tmp_path: Path):
    f = tmp_path / "key.bin"
    f.write_bytes(KEY)
    f.chmod(0o640)
    with pytest.warns(SigningKeyWarning, match=r"key\.bin.*chmod 600"):
        load_signing_key(f)


def test_key_never_appears_in_repr_or_str(tmp_path: Path):
    f = tmp_path / "k"
    f.write_bytes(KEY)
    f.chmod(0o600)
    s = MavlinkSettings(signing_key=KEY)
    codec = MavlinkCodec(MavlinkSettings(signing_key_file=f), "plant", TS)
    codec2 = MavlinkCodec(s, "controller", TS)
    for text in (repr(s), str(s), repr(codec), str(codec), repr(codec2), repr(codec.settings)):
        assert KEY.hex() not in text and repr(KEY) not in text and str(list(KEY)) not in text
    assert codec.signing and codec2.signing


def test_from_table_resolves_key_file_and_names_unknown_keys(tmp_path: Path):
    s = MavlinkSettings.from_table({"vehicle_sysid": 3, "u_scale": 50, "signing_key_file": "k"}, tmp_path)
    assert s.vehicle_sysid == 3 and s.u_scale == 50.0 and s.signing_key_file == tmp_path / "k"
    with pytest.raises(ValueError, match="'sysid'"):
        MavlinkSettings.from_table({"sysid": 1}, tmp_path)
    with pytest.raises(ValueError, match="controller_sysid"):
        MavlinkSettings.from_table({"controller_sysid": 0}, tmp_path)
    with pytest.raises(ValueError, match="same sysid and compid"):
        MavlinkSettings(controller_compid=1)


def test_fast_unpack_equals_pymavlink_decode_for_every_common_message():
    """Unsigned packets skip ``MAVLink.decode`` (which re-checks the CRC in pure Python): the
    fields must come out the same for every message of the dialect, truncated payloads too."""
    import random
    import struct

    from hil.links.mavlink.codec import _unpack

    parser = mavlink.MAVLink(None, 2, 2)
    rng = random.Random(1)
    checked = 0
    for msgid, cls in mavlink.mavlink_map.items():
        for _ in range(10):
            payload = bytes(rng.getrandbits(8) for _ in range(cls.unpacker.size))
            if rng.random() < 0.5:
                payload = payload.rstrip(b"\0")  # MAVLink 2 drops trailing zero bytes
            buf = bytearray(
                bytes([0xFD, len(payload), 0, 0, 7, 1, 1]) + msgid.to_bytes(3, "little") + payload
            )
            crc = mavlink.x25crc(buf[1:])
            crc.accumulate(struct.pack("B", cls.crc_extra))
            buf += struct.pack("<H", crc.crc)
            ref, got = parser.decode(bytearray(buf)), _unpack(cls, bytes(buf))
            for name in cls.fieldnames:
                a, b = getattr(ref, name), getattr(got, name)
                pairs = zip(a, b, strict=True) if isinstance(a, list) else [(a, b)]
                assert all(x == y or (x != x and y != y) for x, y in pairs), (cls.msgname, name)
            checked += 1
    assert checked == 10 * len(mavlink.mavlink_map) >= 2000


def test_native_crc_and_the_pure_python_fallback_agree():
    from fastcrc.crc16 import mcrf4xx

    from hil.links.mavlink.codec import _x25

    rng = random.Random(3)
    for n in range(0, 300, 7):
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert mcrf4xx(b"\x8c", mcrf4xx(data)) == _x25(b"\x8c", _x25(data))
    assert _x25(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def test_a_plant_codec_checks_but_does_not_unpack_the_controller_status_it_drops():
    plant = MavlinkCodec(MavlinkSettings(), "plant", 0.01, values=("actuator_command",))
    ctrl = MavlinkCodec(MavlinkSettings(), "controller", 0.01)
    stranger = MavlinkCodec(MavlinkSettings(controller_sysid=7), "controller", 0.01)
    status = b"".join(raw for _, raw in ctrl.encode(ControllerStatus("RUN", 0.5, -0.1, 3)))
    command = ctrl.encode(ActuatorCommand(12.5, 0, 4))[0][1]
    out = plant.feed(status + command, datagram=True)
    assert [(d.kind, d.value is None, d.reject) for d in out] == [
        ("other", True, None), ("other", True, None), ("heartbeat", True, None),
        ("actuator_command", False, None),
    ]  # fmt: skip
    assert out[3].value.u == pytest.approx(12.5, abs=1e-5) and out[3].value.cycle == 4
    assert plant.stats["accepted"] == 4
    # the sender is still checked on what is not unpacked
    foreign = plant.feed(
        b"".join(raw for _, raw in stranger.encode(ControllerStatus("RUN", 0.5, 0.0, 0))), datagram=True
    )
    assert [d.reject for d in foreign] == ["other_system"] * 3 and plant.stats["other_system"] == 3
