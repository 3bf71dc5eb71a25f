"""E2E profile crc16: CRC-16/CCITT-FALSE, its layout, round trips, profile choice and runs."""

from __future__ import annotations

import itertools
import math

import cantools
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.cli import main
from hil.links.can.bus import parse_bus_spec
from hil.links.can.codec import CRC16_DBC, DEFAULT_DBC, PROFILES, Decoder, Encoder, e2e_crc, frame_layout
from hil.links.can.layout import CRC_ALGORITHMS, crc16_ccitt_false
from hil.log.reader import read_log
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
from hil.values import MODES, ActuatorCommand, ControllerStatus, FaultTruth, PlantState
from tests.conftest import CONFIGS
from tests.test_codec import in_range, out_of_range  # the same value strategies

EPS = 1e-9
LAYOUT = frame_layout(CRC16_DBC)
SEC52 = CONFIGS / "paper_sec5_2.toml"
CRC16_TABLE = '\n[hil]\ne2e_profile = "crc16"\n'


def enc16() -> Encoder:
    return Encoder(dbc_path=CRC16_DBC)


def dec16() -> Decoder:
    return Decoder(dbc_path=CRC16_DBC)


def roundtrip(value):
    frame = enc16().encode(value)
    result = dec16().decode(frame.arbitration_id, frame.data)
    assert result.ok, result.reject
    return frame, result




def flip(data: bytes, *bits: int) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


# ----------------------------------------------------------------------------- CRC


def test_crc16_ccitt_false_check_value_of_123456789_is_0x29b1():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert CRC_ALGORITHMS[16](b"123456789") == 0x29B1
    assert CRC_ALGORITHMS[16].name == "CRC-16/CCITT-FALSE"


def test_crc16_of_empty_data_is_the_init_value_0xffff():
    assert crc16_ccitt_false(b"") == 0xFFFF
    assert crc16_ccitt_false(b"", init=0) == 0


def test_crc16_sits_in_bytes_0_1_low_first_and_covers_data_id_then_bytes_2_to_7():
    frame = enc16().encode(PlantState(1.0, 2.0))
    expected = crc16_ccitt_false(bytes([0x20, 0x01]) + frame.data[2:])
    assert int.from_bytes(frame.data[:2], "little") == expected
    assert e2e_crc(0x120, frame.data, CRC16_DBC) == expected
    assert LAYOUT.crc.covered == (2, 3, 4, 5, 6, 7)
    assert frame_layout(DEFAULT_DBC).crc.covered == (1, 2, 3, 4, 5, 6, 7)


def test_every_one_and_two_bit_error_in_all_8_bytes_is_rejected_as_bad_crc():
    frame = enc16().encode(PlantState(12.345, -6.789))
    dec = dec16()
    patterns = [(b,) for b in range(64)] + list(itertools.combinations(range(64), 2))
    for bits in patterns:
        assert dec.decode(frame.arbitration_id, flip(frame.data, *bits)).reject == "bad_crc", bits
    assert dec.stats["bad_crc"] == 64 + 2016
    assert dec.stats["accepted"] == 0
    assert dec.decode(frame.arbitration_id, frame.data).ok


def test_same_payload_under_another_id_fails_crc16_because_the_data_id_is_covered():
    frame = enc16().encode(PlantState(1.0, 2.0))
    assert dec16().decode(0x121, frame.data).reject == "bad_crc"


VALUES = [
    PlantState(1.5, -2.5),
    ActuatorCommand(3.25, 4, 5),
    FaultTruth(0.5, 6),
    ControllerStatus("SAFE", 0.1, 0.2, 3),
]


@pytest.mark.parametrize(
    ("sender", "receiver"),
    [(DEFAULT_DBC, CRC16_DBC), (CRC16_DBC, DEFAULT_DBC)],
    ids=["crc8_to_crc16", "crc16_to_crc8"],
)
def test_a_frame_of_the_other_profile_is_rejected_as_bad_crc(sender, receiver):
    enc, dec = Encoder(dbc_path=sender), Decoder(dbc_path=receiver)
    for value in VALUES:
        frame = enc.encode(value)
        assert dec.decode(frame.arbitration_id, frame.data).reject == "bad_crc", value
    assert dec.stats["bad_crc"] == 4


def test_a_crc16_receiver_rejects_all_of_4096_crc8_frames_as_bad_crc():
    enc, dec = Encoder(dbc_path=DEFAULT_DBC), dec16()
    for i in range(4096):
        frame = enc.encode(PlantState(0.001 * i, -0.002 * i))
        assert dec.decode(frame.arbitration_id, frame.data).reject == "bad_crc"


def test_a_crc8_receiver_passes_the_crc_of_crc16_frames_only_by_chance_about_1_in_256():
    enc, dec = enc16(), Decoder(dbc_path=DEFAULT_DBC)
    n = 4096
    for i in range(n):
        frame = enc.encode(PlantState(0.001 * i, -0.002 * i))
        dec.decode(frame.arbitration_id, frame.data)
    passed = n - dec.stats["bad_crc"]  # these meet the counter and value checks next
    assert abs(passed - n / 256) <= 4 * math.sqrt(n / 256)  # 16 +- 16


# ----------------------------------------------------------------------------- layout


def test_crc16_dbc_has_the_four_messages_of_hil_dbc_with_the_same_ids_and_signal_names():
    db8 = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    db16 = cantools.database.load_file(str(CRC16_DBC), strict=True)
    assert [(m.name, m.frame_id, m.length) for m in db16.messages] == [
        (m.name, m.frame_id, m.length) for m in db8.messages
    ]
    for m8, m16 in zip(db8.messages, db16.messages, strict=True):
        assert [s.name for s in m16.signals] == [s.name for s in m8.signals]
        assert (m16.get_signal_by_name("CRC").start, m16.get_signal_by_name("CRC").length) == (0, 16)
        assert (m16.get_signal_by_name("Alive").start, m16.get_signal_by_name("Alive").length) == (16, 4)
        assert sum(s.length for s in m16.signals) <= 64


def test_crc16_ranges_and_resolutions_are_2_pow_n_minus_1_times_scale():
    expected = {
        "x1": (20, 1e-4, 52.4287),
        "x2": (20, 1e-4, 52.4287),
        "u": (20, 1e-3, 524.287),
        "f": (16, 1e-3, 32.767),
        "fault_estimate": (14, 2e-3, 16.382),
        "s": (14, 2e-2, 163.82),
    }
    for name, (bits, scale, limit) in expected.items():
        sig = getattr(LAYOUT, name)
        assert (sig.bits, sig.scale) == (bits, scale), name
        assert sig.limit == pytest.approx(limit, abs=1e-12), name
        assert sig.nan_raw == -(2 ** (bits - 1))
    assert LAYOUT.overruns_max == 4095
    assert tuple(LAYOUT.mode_raw) == MODES


def test_crc16_dbc_min_max_of_value_signals_exclude_the_nan_marker():
    db = cantools.database.load_file(str(CRC16_DBC), strict=True)
    for message, signal, conv in [
        ("PlantState", "X1", LAYOUT.x1),
        ("ActuatorCommand", "U", LAYOUT.u),
        ("FaultTruth", "F", LAYOUT.f),
        ("ControllerStatus", "S", LAYOUT.s),
    ]:
        sig = db.get_message_by_name(message).get_signal_by_name(signal)
        assert (sig.minimum, sig.maximum) == pytest.approx((-conv.limit, conv.limit), abs=1e-12)


def test_wire_format_matches_the_crc16_dbc_as_decoded_by_plain_cantools():
    db = cantools.database.load_file(str(CRC16_DBC), strict=True)
    frame = enc16().encode(ActuatorCommand(-123.4567, 9, 70000, safe=True))
    signals = db.decode_message(0x121, frame.data)
    assert signals["U"] == pytest.approx(-123.457, abs=1e-9)
    assert (signals["AckAlive"], signals["Cycle"], signals["Flags"], signals["Alive"]) == (
        9,
        70000 - 65536,
        2,
        0,
    )
    assert signals["CRC"] == int.from_bytes(frame.data[:2], "little")


def test_a_dbc_whose_crc_has_no_known_width_is_refused(tmp_path):
    text = CRC16_DBC.read_text().replace(
        "SG_ CRC : 0|16@1+ (1,0) [0|65535]", "SG_ CRC : 0|12@1+ (1,0) [0|4095]"
    )
    path = tmp_path / "crc12.dbc"
    path.write_text(text)
    with pytest.raises(ValueError, match="CRC: expected an unsigned Intel 8 or 16-bit signal"):
        frame_layout(path)


# ----------------------------------------------------------------------------- round trips


@given(x1=in_range(LAYOUT.x1.limit), x2=in_range(LAYOUT.x2.limit), safe=st.booleans())
def test_crc16_plant_state_round_trip_within_half_resolution_over_full_range(x1, x2, safe):
    frame, result = roundtrip(PlantState(x1, x2, safe))
    assert abs(result.value.x1 - x1) <= 0.5e-4 + EPS
    assert abs(result.value.x2 - x2) <= 0.5e-4 + EPS
    assert result.value.safe is safe
    assert frame.saturated is False and result.flags == (0b10 if safe else 0)


@given(u=in_range(LAYOUT.u.limit), ack=st.integers(0, 15), cycle=st.integers(0, 10**7), safe=st.booleans())
def test_crc16_actuator_command_round_trip_within_half_resolution_and_cycle_mod_65536(u, ack, cycle, safe):
    frame, result = roundtrip(ActuatorCommand(u, ack, cycle, safe))
    assert abs(result.value.u - u) <= 0.5e-3 + EPS
    assert (result.value.ack_alive, result.value.cycle, result.value.safe) == (ack, cycle % 65536, safe)
    assert frame.saturated is False


@given(f=in_range(LAYOUT.f.limit), step=st.integers(0, 2**40))
def test_crc16_fault_truth_round_trip_within_half_resolution_and_step_mod_2_24(f, step):
    _, result = roundtrip(FaultTruth(f, step))
    assert abs(result.value.f - f) <= 0.5e-3 + EPS
    assert result.value.step == step % 2**24


@given(
    mode=st.sampled_from(MODES),
    fault_estimate=in_range(LAYOUT.fault_estimate.limit),
    s=in_range(LAYOUT.s.limit),
    overruns=st.integers(0, 10**6),
)
def test_crc16_controller_status_round_trip_and_overruns_saturate_at_4095(mode, fault_estimate, s, overruns):
    frame, result = roundtrip(ControllerStatus(mode, fault_estimate, s, overruns))
    assert result.value.mode == mode
    assert abs(result.value.fault_estimate - fault_estimate) <= 1e-3 + EPS
    assert abs(result.value.s - s) <= 1e-2 + EPS
    assert result.value.overruns == min(overruns, 4095)
    assert frame.saturated is False


@given(x1=out_of_range(LAYOUT.x1.limit, 1e-4), u=out_of_range(LAYOUT.u.limit, 1e-3))
def test_crc16_values_beyond_the_range_saturate_to_the_edge_with_sign_and_flag(x1, u):
    frame, result = roundtrip(PlantState(x1, 0.0))
    assert result.value.x1 == math.copysign(52.4287, x1)
    assert frame.saturated and result.saturated and result.flags & 0b1
    frame, result = roundtrip(ActuatorCommand(u, 0, 0))
    assert result.value.u == math.copysign(524.287, u)
    assert frame.saturated and result.saturated
    frame, result = roundtrip(FaultTruth(x1, 0))
    assert result.value.f == math.copysign(32.767, x1)
    assert frame.saturated and result.saturated
    frame, result = roundtrip(ControllerStatus("RUN", x1, u, 0))
    assert (result.value.fault_estimate, result.value.s) == (
        math.copysign(16.382, x1),
        math.copysign(163.82, u),
    )
    assert frame.saturated and result.flags == 0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize(
    "make",
    [
        lambda v: PlantState(v, 0.0),
        lambda v: PlantState(0.0, v),
        lambda v: ActuatorCommand(v, 0, 0),
        lambda v: FaultTruth(v, 0),
        lambda v: ControllerStatus("RUN", v, 0.0, 0),
        lambda v: ControllerStatus("RUN", 0.0, v, 0),
    ],
)
def test_crc16_nan_and_inf_are_sent_as_the_reserved_marker_and_rejected_as_non_finite(bad, make):
    frame = enc16().encode(make(bad))
    dec = dec16()
    assert frame.saturated is False
    assert dec.decode(frame.arbitration_id, frame.data).reject == "non_finite"
    assert dec.stats["non_finite"] == 1


def test_crc16_nan_marker_of_x1_is_raw_minus_2_pow_19():
    frame = enc16().encode(PlantState(float("nan"), 0.0))
    raw = int.from_bytes(frame.data, "little") >> 24 & 0xFFFFF
    assert raw == 0x80000


# ----------------------------------------------------------------------------- configuration


def write(tmp_path, text: str, name: str = "sc.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_e2e_profile_defaults_to_crc8_and_crc16_selects_hil_crc16_dbc(tmp_path, sec52):
    assert sec52.hil.e2e_profile == "crc8" and sec52.hil.dbc_path == DEFAULT_DBC
    sc = load_scenario(write(tmp_path, SEC52.read_text() + CRC16_TABLE))
    assert sc.hil.e2e_profile == "crc16"
    assert sc.hil.dbc_path == CRC16_DBC == PROFILES["crc16"]
    assert CRC16_DBC.name == "hil_crc16.dbc"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            '[hil]\ne2e_profile = "x"\n',
            "[hil]: bad value for 'e2e_profile': expected one of crc8, crc16, got 'x'",
        ),
        (
            "[hil]\ne2e_profile = 16\n",
            "[hil]: bad value for 'e2e_profile': expected one of crc8, crc16, got 16",
        ),
        (
            CRC16_TABLE + "\n[hil.plausibility]\nx1 = [-60.0, 60.0]\n",
            "[hil.plausibility] x1: [-60, 60] exceeds +-52.4287, the range of X1 in e2e_profile 'crc16' (a saturated value would pass the limit)",
        ),
        (
            CRC16_TABLE + "\n[hil.plausibility]\nu = [-100.0, 600.0]\n",
            "[hil.plausibility] u: [-100, 600] exceeds +-524.287, the range of U in e2e_profile 'crc16' (a saturated value would pass the limit)",
        ),
        (
            "\n[hil.plausibility]\nx2 = [-90.0, 0.0]\n",
            "[hil.plausibility] x2: [-90, 0] exceeds +-83.8861, the range of X2 in e2e_profile 'crc8' (a saturated value would pass the limit)",
        ),
    ],
    ids=["unknown_name", "not_a_string", "x1_beyond_crc16", "u_beyond_crc16", "x2_beyond_crc8"],
)
def test_bad_e2e_profile_or_limit_beyond_its_range_is_a_one_line_config_error_exit_2(
    tmp_path, capsys, table, message
):
    path = write(tmp_path, SEC52.read_text() + table)
    assert main(["sim", str(path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"hil: error: {path}: {message}"]


def test_limits_beyond_crc16_but_within_crc8_are_fine_with_crc8(tmp_path):
    sc = load_scenario(write(tmp_path, SEC52.read_text() + "\n[hil.plausibility]\nx1 = [-60.0, 60.0]\n"))
    assert sc.hil.plausibility.x1 == (-60.0, 60.0)


# ----------------------------------------------------------------------------- runs


@pytest.fixture(scope="module")
def crc16_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("crc16") / "sec52_crc16.toml"
    path.write_text(SEC52.read_text() + CRC16_TABLE)
    return path


@pytest.fixture(scope="module")
def sec52_crc16(crc16_path):
    return load_scenario(crc16_path)


def test_sim_codec_with_crc16_quantises_states_to_1e_4_and_commands_to_1e_3(sec52_crc16, sec52):
    tr = simulate(sec52_crc16, "anneftcs", codec=True)
    x1 = np.asarray(tr["x1"])
    assert np.array_equal(np.round(x1 * 1e4) * 1e-4, x1)
    assert not np.array_equal(x1, np.asarray(simulate(sec52, "anneftcs", codec=True)["x1"]))


def test_lockstep_crc16_over_virtual_bus_is_bit_identical_to_crc16_codec_sim(sec52_crc16, sec52):
    sim = simulate(sec52_crc16, "anneftcs", codec=True)
    outcome, plant_code = run_hil(
        sec52_crc16, parse_bus_spec("virtual:crc16-lockstep"), lockstep=True, duration=None, keep_trace=True
    )
    assert plant_code == 0
    tr = outcome.trace
    assert len(tr) == 3000 and outcome.stats.cycles == 3000
    assert tr["u"].tobytes() == sim["u"].tobytes()
    assert tr["x1"].tobytes() == sim["x1"].tobytes()
    assert np.array_equal(tr["t"], sim["t"])
    # States to 1e-4 and commands to 1e-3 (crc8: 1e-5, 1e-4) move x1 by about 0.01 at most.
    assert np.max(np.abs(tr["x1"] - simulate(sec52, "anneftcs")["x1"])) <= 0.02
    _, passed, data = summarize(sec52_crc16, outcome)
    assert passed and all(c["passed"] and not c["skipped"] for c in data["criteria"])
    dec = outcome.port.decoder.stats
    assert dec["accepted"] == 6000 and dec["bad_crc"] == 0


def test_a_crc16_run_attaches_hil_crc16_dbc_and_its_frames_carry_crc16(crc16_path, tmp_path):
    log = tmp_path / "run.mcap"
    assert main(["run", str(crc16_path), "--bus", "virtual:crc16-log", "--lockstep", "--log", str(log)]) == 0
    contents = read_log(log)
    assert contents.attachments["hil.dbc"] == CRC16_DBC.read_bytes()
    assert contents.attachments["hil.dbc"] != DEFAULT_DBC.read_bytes()
    tx = [f for f in contents.frames if f["direction"] == "tx"]
    assert len(tx) >= 6003
    for f in tx[:100]:
        data = bytes.fromhex(f["data"])
        data_id = LAYOUT.messages[f["kind"]].frame_id
        assert int.from_bytes(data[:2], "little") == e2e_crc(data_id, data, CRC16_DBC)
    assert contents.summary["frames"]["accepted"] == 6000 and contents.summary["frames"]["bad_crc"] == 0
