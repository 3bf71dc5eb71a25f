"""Your own frame layout: a scenario's [hil.dbc] maps x1, x2, u (and f) onto a user DBC.

The test layouts under tests/data are unlike configs/hil.dbc: an extended id, Motorola
signals, an unsigned signal with an offset, a 20-bit signal with an offset, a float
signal, short frames, unmapped signals; actuator.dbc has no E2E, actuator_e2e.dbc carries
the built-in CRC and alive counter in its own signals.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from firmware_model import Anneftcs
from hil.cli import main
from hil.links.can.bus import parse_bus_spec
from hil.links.can.codec import Decoder, Encoder
from hil.links.can.layout import REJECT_REASONS, crc8_j1850
from hil.links.can.port import CanPort, id_filters
from hil.links.checks.plausibility import PlausibilitySettings
from hil.links.open import CanLink
from hil.log.reader import read_log
from hil.nodes.runner import control, plant_node, run_hil, summarize
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, PlantState
from tests.netns_guard import require_private_netns

DATA = Path(__file__).resolve().parent / "data"
PLAIN = DATA / "actuator.toml"  # e2e = "none", with FaultTruth
E2E = DATA / "actuator_e2e.toml"  # e2e = "hil", ack, no FaultTruth
STATE_ID, COMMAND_ID, FAULT_ID = 0x10FF1020, 0x0A5, 0x3F0
ANGLE, RATE, TORQUE = 0.002, 0.002, 0.001  # resolutions, as the DBC says


def half(resolution: float) -> float:
    return resolution / 2 * (1 + 1e-9)


@pytest.fixture(scope="module")
def plain():
    return load_scenario(PLAIN)


@pytest.fixture(scope="module")
def e2e():
    return load_scenario(E2E)


def codec(sc, **kw):
    h = sc.hil
    return Encoder(h.frame_ids(), h.layout), Decoder(h.frame_ids(), h.layout, **kw)


def through(enc, dec, value):
    frame = enc.encode(value)
    return frame, dec.decode(frame.arbitration_id, frame.data, frame.extended)


# --------------------------------------------------------------------------- mapping


def test_ids_come_from_the_user_dbc_with_the_state_on_an_extended_id(plain, e2e):
    for sc in (plain, e2e):
        ids = sc.hil.frame_ids()
        assert (ids.plant_state, ids.actuator_command, ids.controller_status) == (STATE_ID, COMMAND_ID, None)
        assert ids.extended == {"plant_state"}
    assert plain.hil.frame_ids().fault_truth == FAULT_ID and e2e.hil.frame_ids().fault_truth is None
    assert plain.hil.dbc_path == DATA / "actuator.dbc"


@pytest.mark.parametrize("x1, x2", [(1.2345678, -3.2109876), (-59.9969, 54.9969), (0.0011, -0.0009), (0.0, 0.0)])
def test_states_round_trip_within_half_a_resolution_and_match_plain_cantools(plain, x1, x2):
    enc, dec = codec(plain)
    frame, res = through(enc, dec, PlantState(x1, x2))
    assert frame.extended and frame.arbitration_id == STATE_ID and len(frame.data) == 6
    assert res.ok and not res.saturated
    assert abs(res.value.x1 - x1) <= half(ANGLE) and abs(res.value.x2 - x2) <= half(RATE)
    db = cantools.database.load_file(DATA / "actuator.dbc")
    got = db.decode_message(STATE_ID, frame.data)
    assert got["Angle"] == pytest.approx(res.value.x1, abs=1e-12)
    assert got["Rate"] == pytest.approx(res.value.x2, abs=1e-12)
    assert got["Health"] == 0  # unmapped: its initial value


def test_commands_round_trip_with_the_offset_and_unmapped_signals_at_their_initial_value(plain):
    enc, dec = codec(plain)
    for u in (-28.2293, 8.98617, 0.25, 0.0, -509.9):
        frame, res = through(enc, dec, ActuatorCommand(u, 0, 0))
        assert not frame.extended and frame.arbitration_id == COMMAND_ID and len(frame.data) == 4
        assert res.ok and abs(res.value.u - u) <= half(TORQUE)
        raw = int.from_bytes(frame.data[:3], "little") & 0xFFFFF
        raw = raw - (1 << 20) if raw & 0x80000 else raw
        assert raw == round((u - 0.25) / TORQUE)  # offset 0.25: raw -250 is u = 0
        assert (frame.data[2] >> 4) & 1 == 1  # Enable: GenSigStartValue 1


def test_values_beyond_a_signals_dbc_range_saturate_at_its_edge_and_are_flagged(plain):
    enc, dec = codec(plain)
    frame, res = through(enc, dec, PlantState(100.0, -1e9))
    assert frame.saturated and res.saturated
    assert (res.value.x1, res.value.x2) == (60.0, -55.0)
    frame, res = through(enc, dec, ActuatorCommand(math.inf, 0, 0))
    assert frame.saturated and res.value.u == pytest.approx(510.0, abs=1e-9)
    frame, res = through(enc, dec, ActuatorCommand(-600.0, 0, 0))
    assert frame.saturated and res.value.u == pytest.approx(-510.0, abs=1e-9)
    _, res = through(enc, dec, PlantState(59.99, 0.0))
    assert not res.saturated


def test_out_of_range_raw_values_nan_and_plausibility_limits_are_rejected_and_counted(plain):
    narrow = PlausibilitySettings(x1=(-10.0, 10.0))
    enc, dec = codec(plain, plausibility=narrow)
    db = cantools.database.load_file(DATA / "actuator.dbc")
    msg = db.get_message_by_name("RollState")
    # Rate raw 0 is -65 rad/s, outside the DBC's [-55|55]; Angle raw 32767 is 65.534 > 60.
    for raw in ({"Angle": 0, "Rate": 0, "Health": 0}, {"Angle": 32767, "Rate": 32500, "Health": 0}):
        res = dec.decode(STATE_ID, msg.encode(raw, scaling=False, strict=False), True)
        assert res.reject == "invalid_value"
    res = dec.decode(STATE_ID, enc.encode(PlantState(20.0, 0.0)).data, True)
    assert res.reject == "implausible"
    _, res = through(enc, dec, FaultTruth(math.nan, 3))  # Fault is a float signal: NaN travels
    assert res.reject == "non_finite"
    with pytest.raises(ValueError, match="integer signal"):
        enc.encode(PlantState(math.nan, 0.0))
    assert dec.stats["invalid_value"] == 2 and dec.stats["implausible"] == 1 and dec.stats["non_finite"] == 1
    assert dec.rejected_total == 4 and dec.stats["accepted"] == 0
    assert dec.decode(STATE_ID & 0x7FF, enc.encode(PlantState(1, 1)).data, False).reject == "unknown_id"


def test_without_e2e_every_frame_is_new_and_the_counter_is_the_receivers_count(plain):
    enc, dec = codec(plain)
    frame = enc.encode(PlantState(1.0, 1.0))
    results = [dec.decode(frame.arbitration_id, frame.data, True) for _ in range(3)]
    assert [r.reject for r in results] == [None, None, None]  # a repeat cannot be told
    assert [r.alive for r in results] == [0, 1, 2]
    assert enc.encode(ControllerStatus("RUN", 0.0, 0.0, 0)) is None  # not in a user layout


def test_e2e_hil_puts_crc8_and_the_counter_in_the_users_signals_and_rejects_copies(e2e):
    enc, dec = codec(e2e)
    frames = [enc.encode(PlantState(0.5 * i, -0.1 * i)) for i in range(18)]
    for i, frame in enumerate(frames):
        data = frame.data
        assert data[1] & 0xF == i % 16 == frame.alive  # Counter
        data_id = bytes((STATE_ID & 0xFF, (STATE_ID >> 8) & 0xFF))
        assert data[0] == crc8_j1850(data_id + data[1:])
        res = dec.decode(STATE_ID, data, True)
        assert res.ok and abs(res.value.x1 - 0.5 * i) <= half(ANGLE)
    assert dec.decode(STATE_ID, frames[-1].data, True).reject == "stale"
    bad = bytes([frames[-1].data[0] ^ 1]) + frames[-1].data[1:]
    assert dec.decode(STATE_ID, bad, True).reject == "bad_crc"
    cmd = enc.encode(ActuatorCommand(3.5, ack_alive=11, cycle=0))
    res = dec.decode(COMMAND_ID, cmd.data, False)
    assert res.ok and res.value.ack_alive == 11 and cmd.data[1] >> 4 == 11  # Echo


# --------------------------------------------------------------------------- config errors


BASE = """[run]
duration = 1.0
ts = 0.01
x0 = [1.0, -1.0]
controller = "ismc"
[plant]
model = "system21"
[fault]
profile = "paper_eq22"
[controller.ismc]
c1 = 5.0
c2 = 6.0
k = 3.0
"""
TABLE = {
    "file": "actuator.dbc",
    "state": "RollState",
    "x1": "Angle",
    "x2": "Rate",
    "command": "AileronCmd",
    "u": "Torque",
}


def scenario_text(**changes: str | None) -> str:
    table = {**TABLE, **changes}
    lines = "".join(f'{k} = "{v}"\n' for k, v in table.items() if v is not None)
    return BASE + "[hil.dbc]\n" + lines


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"file": "missing.dbc"}, "[hil.dbc] file: cannot read {data}/missing.dbc (No such file or directory)"),
        ({"state": "RollStat"}, "[hil.dbc] state: actuator.dbc has no message 'RollStat' (messages: AileronCmd, FaultLog, RollState)"),
        ({"x1": "Angel"}, "[hil.dbc] x1: message 'RollState' of actuator.dbc has no signal 'Angel' (signals: Angle, Rate, Health)"),
        ({"u": "Torq"}, "[hil.dbc] u: message 'AileronCmd' of actuator.dbc has no signal 'Torq' (signals: Torque, Enable)"),
        ({"e2e": "crc"}, "[hil.dbc] e2e: expected one of 'none', 'hil', got 'crc'"),
        ({"colour": "red"}, "[hil.dbc] colour: unknown key; expected one of file, state, x1, x2, command, u, e2e, crc, alive, ack, fault, f, step, command_safe, state_safe, status, mode, fault_estimate, s, overruns"),
        ({"x2": None}, "[hil.dbc] x2: missing value"),
        ({"e2e": "hil"}, '[hil.dbc] crc: missing value: e2e = "hil" needs the names of its crc and alive signals'),
        ({"ack": "Enable"}, '[hil.dbc] ack: only with e2e = "hil" (now "none")'),
        ({"fault": "FaultLog", "f": "Fault"}, "[hil.dbc] step: missing value: FaultTruth needs all of fault, f, step"),
        ({"fault": "FaultLog", "f": "Fault", "step": "Fault"}, "[hil.dbc] step: message 'FaultLog' of actuator.dbc: signal 'Fault' must be an unsigned 24-bit integer (hil counts plant samples modulo 2^24)"),
        ({"command_safe": "Safe"}, "[hil.dbc] command_safe: message 'AileronCmd' of actuator.dbc has no signal 'Safe' (signals: Torque, Enable)"),
        ({"state_safe": "Healthy"}, "[hil.dbc] state_safe: message 'RollState' of actuator.dbc has no signal 'Healthy' (signals: Angle, Rate, Health)"),
        ({"command_safe": "Torque"}, "[hil.dbc] command_safe: message 'AileronCmd' of actuator.dbc: signal 'Torque' already carries another value"),
        ({"status": "Status"}, "[hil.dbc] status: actuator.dbc has no message 'Status' (messages: AileronCmd, FaultLog, RollState)"),
        ({"mode": "Health"}, "[hil.dbc] mode: only with 'status' (the message carrying ControllerStatus)"),
        ({"status": "FaultLog", "mode": "Mode"}, "[hil.dbc] mode: message 'FaultLog' of actuator.dbc has no signal 'Mode' (signals: Fault, Sample)"),
        ({"status": "FaultLog", "mode": "Fault"}, "[hil.dbc] mode: message 'FaultLog' of actuator.dbc: signal 'Fault' must be an integer signal"),
        ({"status": "FaultLog", "fault_estimate": "Faults"}, "[hil.dbc] fault_estimate: message 'FaultLog' of actuator.dbc has no signal 'Faults' (signals: Fault, Sample)"),
        ({"status": "RollState"}, "[hil.dbc] command: state, command, fault and status must name different messages"),
    ],
)  # fmt: skip
def test_every_bad_name_is_one_config_line_naming_file_message_and_signal(tmp_path, capsys, changes, expected):
    path = DATA / f"bad-{tmp_path.name}.toml"  # next to the DBC: file is relative to the scenario
    path.write_text(scenario_text(**changes))
    try:
        assert main(["sim", str(path)]) == 2
    finally:
        path.unlink()
    err = capsys.readouterr().err
    assert err == f"hil: error: {path}: {expected.format(data=DATA)}\n"


def test_a_user_dbc_replaces_e2e_profile_and_ids(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(file=str(DATA / "actuator.dbc")).replace("[hil.dbc]", '[hil]\ne2e_profile = "crc16"\n[hil.dbc]'))
    assert main(["sim", str(path)]) == 2
    assert capsys.readouterr().err == f"hil: error: {path}: [hil] e2e_profile: not with [hil.dbc]: the user DBC gives its protection\n"


def test_plausibility_limits_beyond_the_user_signals_range_are_a_config_error(tmp_path, capsys):
    path = tmp_path / "s.toml"
    text = scenario_text(file=str(DATA / "actuator.dbc")).replace("[hil.dbc]", "[hil.plausibility]\nx2 = [-60.0, 50.0]\n[hil.dbc]")
    path.write_text(text)
    assert main(["sim", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"hil: error: {path}: [hil.plausibility] x2: [-60, 50] exceeds +-55, the range of Rate in "
        "actuator.dbc (a saturated value would pass the limit)\n"
    )


def test_lockstep_without_e2e_is_a_config_error_saying_why(capsys):
    assert main(["run", str(PLAIN), "--lockstep", "--bus", "virtual:user-none", "--no-log"]) == 2
    assert capsys.readouterr().err == (
        f'hil: error: {PLAIN}: [hil.dbc] e2e: lockstep needs e2e = "hil" (now "none"): without alive '
        "counters the plant cannot tell a repeated command from a new one\n"
    )


# --------------------------------------------------------------------------- on a bus


def test_kernel_filters_use_the_29_bit_form_for_an_extended_id_and_pass_only_it(plain):
    ids = plain.hil.frame_ids()
    assert id_filters(ids, ("plant_state", "fault_truth")) == [
        {"can_id": FAULT_ID, "can_mask": 0x7FF, "extended": False},
        {"can_id": STATE_ID, "can_mask": 0x1FFFFFFF, "extended": True},
    ]
    assert id_filters(ids, ("controller_status",)) == []  # not in the layout: no filter
    with can.Bus(interface="virtual", channel="user-filter") as tx, can.Bus(interface="virtual", channel="user-filter") as rx:
        port = CanPort(rx, accepts=("plant_state",), ids=ids, dbc_path=plain.hil.layout)
        good = Encoder(ids, plain.hil.layout).encode(PlantState(0.5, -0.25))
        for can_id, ext in ((STATE_ID & 0x7FF, False), (STATE_ID + 1, True), (STATE_ID, True)):
            tx.send(can.Message(arbitration_id=can_id, is_extended_id=ext, data=good.data))
        got = port.receive(1.0)
        assert got is not None and got.kind == "plant_state" and got.value.x1 == 0.5
        assert port.receive(0.1) is None
        assert port.received == 1  # the two look-alikes never reached Python's decoder


def test_lockstep_on_a_user_dbc_with_e2e_is_bit_identical_to_sim_codec_and_passes(e2e, tmp_path):
    sim = simulate(e2e, codec=True)
    log_path = tmp_path / "frames.log"
    with can.Bus(interface="virtual", channel="user-lockstep") as spy:  # a third handle: the dump
        outcome, plant_code = run_hil(
            e2e, parse_bus_spec("virtual:user-lockstep"), lockstep=True, duration=None, keep_trace=True
        )
        # The virtual bus keeps every frame of the run in the spy's (unbounded) queue: dumped
        # after the run, nothing is lost to a reader thread lagging behind on a busy machine.
        with can.Logger(str(log_path)) as logger:
            while (msg := spy.recv(0)) is not None:
                logger(msg)
    assert plant_code == 0
    tr = outcome.trace
    assert len(tr) == 1000 and outcome.stats.cycles == 1000
    assert tr["u"].tobytes() == sim["u"].tobytes()
    assert tr["x1"].tobytes() == sim["x1"].tobytes() and tr["x2"].tobytes() == sim["x2"].tobytes()
    # Angle at 0.002 moves x1 little: the loop still settles as on the built-in layout.
    assert np.max(np.abs(tr["x1"] - simulate(e2e)["x1"])) <= 0.02
    _, passed, data = summarize(e2e, outcome)
    assert passed
    # the fault criterion is not judged (no FaultTruth): neither passed nor failed
    assert [(c["passed"], c["skipped"]) for c in data["criteria"]] == [(True, False), (True, False), (False, True)]
    assert data["criteria_counts"] == {"total": 3, "judged": 2, "passed": 2, "failed": 0, "not_judged": 1}
    assert "no FaultTruth" in data["criteria"][2]["reason"]
    assert np.isnan(tr["f"]).all()
    dec = outcome.port.decoder.stats
    assert dec["accepted"] == 1000 and dec["bad_crc"] == 0 and dec["lost"] == 0
    check_dump_matches_trace(
        [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log_path))], DATA / "actuator_e2e.dbc", tr
    )


def check_dump_matches_trace(frames: list[tuple[int, bytes]], dbc: Path, tr) -> None:
    """Frames decoded with the user DBC by plain cantools match the trace's x1, x2, u.

    Copies (lockstep re-sends, the same bytes again) are dropped; the last command is the
    shutdown's safe command.
    """
    db = cantools.database.load_file(dbc)
    states: list[dict] = []
    commands: list[dict] = []
    last: dict[int, bytes] = {}
    for can_id, data in frames:
        if last.get(can_id) == data:
            continue
        last[can_id] = data
        if can_id == STATE_ID:
            states.append(db.decode_message(can_id, data))
        elif can_id == COMMAND_ID:
            commands.append(db.decode_message(can_id, data))
    n = len(tr["u"])
    assert len(states) >= n and len(commands) >= n
    x1 = np.array([s["Angle"] for s in states[:n]])
    x2 = np.array([s["Rate"] for s in states[:n]])
    u = np.array([c["Torque"] for c in commands[:n]])
    assert np.max(np.abs(x1 - tr["x1"])) <= half(ANGLE)
    assert np.max(np.abs(x2 - tr["x2"])) <= half(RATE)
    assert np.max(np.abs(u - tr["u"])) <= half(TORQUE)


@pytest.mark.timing
def test_realtime_over_udp_on_a_user_dbc_without_e2e_passes_and_its_mcap_frames_decode_with_cantools(tmp_path):
    require_private_netns()
    log = tmp_path / "rt.mcap"
    assert main(["run", str(PLAIN), "--bus", "udp", "--duration", "10", "--log", str(log)]) == 0
    contents = read_log(log)
    assert contents.attachments["hil.dbc"] == (DATA / "actuator.dbc").read_bytes()
    crit = contents.summary["criteria"]
    assert [(c["passed"], c["skipped"]) for c in crit] == [(True, False)] * 3
    rx = [(f["id"], bytes.fromhex(f["data"])) for f in contents.frames if f["direction"] == "rx" and f.get("reject") is None]
    tx = [(f["id"], bytes.fromhex(f["data"])) for f in contents.frames if f["direction"] == "tx"]
    check_realtime_dump(rx + tx, DATA / "actuator.dbc", contents.cycles)
    db = cantools.database.load_file(DATA / "actuator.dbc")
    faults = [db.decode_message(i, d) for i, d in rx if i == FAULT_ID]
    assert len(faults) >= 990 and all(f["Fault"] == 0.0 for f in faults)  # paper_eq22: 0 before 10 s


def check_realtime_dump(frames: list[tuple[int, bytes]], dbc: Path, cycles: list[dict], min_stepped: int = 950) -> None:
    """Frames of a real-time run decoded by plain cantools match the logged cycles: each
    stepped cycle's x1, x2 is a state on the bus, and the commands are the cycles' u in order
    (one per cycle after INIT). No E2E: equal frames are not copies, nothing is dropped."""
    db = cantools.database.load_file(dbc)
    states = {
        (round(m["Angle"], 6), round(m["Rate"], 6))
        for m in (db.decode_message(i, d) for i, d in frames if i == STATE_ID)
    }
    stepped = [c for c in cycles if c.get("stepped")]
    assert len(stepped) >= min_stepped  # real time: a loaded machine overruns a few cycles
    assert all((round(c["x1"], 6), round(c["x2"], 6)) in states for c in stepped)
    u = np.array([db.decode_message(i, d)["Torque"] for i, d in frames if i == COMMAND_ID])
    # The first command goes out twice (its copy confirms the new sequence at the plant).
    assert u[0] == u[1]
    u = u[1:]
    logged = np.array([c["u"] for c in cycles if c["mode"] != "INIT"])
    assert len(u) >= len(logged)  # and the shutdown's safe command
    assert np.max(np.abs(u[: len(logged)] - logged)) <= half(TORQUE)


# --------------------------------------------------------------------------- safe flags, ControllerStatus

STATUS_DBC = DATA / "actuator_status.dbc"  # actuator_e2e.dbc + Failsafe, SafeCmd, RollCtrlStatus
STATUS_ID = 166
STATUS_KEYS = (
    'command_safe = "SafeCmd"\nstate_safe = "Failsafe"\nstatus = "RollCtrlStatus"\n'
    'mode = "CtrlMode"\nfault_estimate = "FaultEst"\ns = "Surface"\noverruns = "Overruns"\n'
)
FAULT_EST, SURFACE = 0.001, 0.01


def status_scenario(tmp_path: Path, keys: str = STATUS_KEYS, dbc: Path = STATUS_DBC):
    """actuator_e2e.toml on actuator_status.dbc, with the safe flags and ControllerStatus mapped."""
    text = E2E.read_text().replace('file = "actuator_e2e.dbc"', f'file = "{dbc}"\n{keys}')
    path = tmp_path / "status.toml"
    path.write_text(text)
    return load_scenario(path)


def test_safe_flags_and_controller_status_go_in_the_users_signals(tmp_path):
    sc = status_scenario(tmp_path)
    assert sc.hil.frame_ids().controller_status == STATUS_ID
    enc, dec = codec(sc)
    db = cantools.database.load_file(STATUS_DBC)
    for safe in (False, True):
        frame, res = through(enc, dec, PlantState(0.5, -0.25, safe=safe))
        assert res.ok and res.value.safe is safe and db.decode_message(STATE_ID, frame.data)["Failsafe"] == safe
        frame, res = through(enc, dec, ActuatorCommand(0.0 if safe else 3.5, 0, 0, safe=safe))
        assert res.ok and res.value.safe is safe and db.decode_message(COMMAND_ID, frame.data)["SafeCmd"] == safe
    frame, res = through(enc, dec, ActuatorCommand(0.0, 0, 0))  # the flag says: not safe, whatever u
    assert res.ok and not res.value.safe
    for mode, raw in (("INIT", 0), ("RUN", 5), ("SAFE", 9), ("STOPPED", 15)):
        frame, res = through(enc, dec, ControllerStatus(mode, -1.2345, 42.424, 7))
        got = db.decode_message(STATUS_ID, frame.data, decode_choices=False)
        assert got["CtrlMode"] == raw and str(db.decode_message(STATUS_ID, frame.data)["CtrlMode"]) == mode
        assert abs(got["FaultEst"] + 1.2345) <= half(FAULT_EST) and abs(got["Surface"] - 42.424) <= half(SURFACE)
        assert got["Overruns"] == 7 and got["Spare"] == 0
        assert res.ok and res.value.mode == mode and res.value.overruns == 7
    frame = enc.encode(ControllerStatus("SAFE", math.nan, 1e9, 1000))  # NaN: the initial value; beyond: the edge
    got = db.decode_message(STATUS_ID, frame.data)
    assert frame.saturated and (got["FaultEst"], got["Surface"], got["Overruns"]) == (0, 300, 255)


def test_without_a_safe_flag_the_safe_command_to_the_bit_is_safe_and_exempt_from_du(plain):
    enc, dec = codec(plain, plausibility=PlausibilitySettings())  # du_rate 2000 per s: 20 per sample
    _, res = through(enc, dec, ActuatorCommand(-25.0, 0, 0))
    assert res.ok and not res.value.safe
    _, res = through(enc, dec, ActuatorCommand(0.0, 0, 1))  # a jump of 25 > 20: the safe command
    assert res.ok and res.value.safe and res.value.u == 0.0
    _, res = through(enc, dec, ActuatorCommand(-25.0, 0, 2))  # leaving SAFE: exempt too
    assert res.ok and not res.value.safe
    _, res = through(enc, dec, ActuatorCommand(TORQUE, 0, 3))  # one resolution off: checked
    assert res.reject == "implausible" and dec.stats["implausible"] == 1


def test_a_safe_command_a_user_signal_cannot_carry_exactly_needs_a_safe_flag(tmp_path, capsys):
    path = tmp_path / "s.toml"
    text = scenario_text(file=str(DATA / "actuator.dbc")).replace("[hil.dbc]", "[hil]\nsafe_command = 0.0004\n[hil.dbc]")
    path.write_text(text)
    assert main(["sim", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"hil: error: {path}: [hil.dbc] command_safe: missing value: message 'AileronCmd' of "
        "actuator.dbc: signal 'Torque' cannot carry the safe command 0.0004 exactly (nearest "
        "0.0), so a safe command cannot be told by its value; name a safe flag signal or put "
        "[hil] safe_command on the signal's grid\n"
    )
    path.write_text(text + 'command_safe = "Enable"\n')
    assert main(["sim", str(path)]) == 0


def test_a_mode_signal_without_a_value_table_uses_the_builtin_numbering_and_one_lacking_a_mode_is_an_error(tmp_path, capsys):
    dbc = tmp_path / "status.dbc"
    text = STATUS_DBC.read_text()
    dbc.write_text(text.replace('VAL_ 166 CtrlMode 0 "INIT" 5 "RUN" 9 "SAFE" 15 "STOPPED" ;\n', ""))
    sc = status_scenario(tmp_path, dbc=dbc)
    frame = Encoder(sc.hil.frame_ids(), sc.hil.layout).encode(ControllerStatus("SAFE", 0.0, 0.0, 0))
    assert cantools.database.load_file(dbc).decode_message(STATUS_ID, frame.data)["CtrlMode"] == 2
    dbc = tmp_path / "status_off.dbc"  # another file: a layout is read once per mapping
    dbc.write_text(text.replace('15 "STOPPED"', '15 "OFF"'))
    path = tmp_path / "s.toml"
    path.write_text(E2E.read_text().replace('file = "actuator_e2e.dbc"', f'file = "{dbc}"\n{STATUS_KEYS}'))
    assert main(["sim", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"hil: error: {path}: [hil.dbc] mode: message 'RollCtrlStatus' of status_off.dbc: "
        "signal 'CtrlMode': its value table has no STOPPED (it must name the modes INIT, RUN, SAFE, STOPPED)\n"
    )


class FailsOnce(Anneftcs):
    """Fails on its ``at``-th step (a command fault: the node enters SAFE), else ANNEFTCS."""

    def __init__(self, params, at: int) -> None:
        super().__init__(params)
        self.at, self.steps = at, 0

    def step(self, *args, **kwargs):
        self.steps += 1
        if self.steps == self.at:
            raise RuntimeError("injected model failure")
        return super().step(*args, **kwargs)


def lockstep_with_a_command_fault(sc, monkeypatch, channel: str, cycles: int = 200, at: int = 3):
    """A lockstep run over the virtual bus whose controller faults on its ``at``-th step."""
    build = type(sc).build_controller
    monkeypatch.setattr(type(sc), "build_controller", lambda self, name=None: FailsOnce(build(self, name).params, at))
    frames: list[can.Message] = []
    with (
        can.Bus(interface="virtual", channel=channel) as controller_bus,
        can.Bus(interface="virtual", channel=channel) as plant_bus,
        can.Bus(interface="virtual", channel=channel) as spy,
    ):
        plant = plant_node(sc, CanLink.wrap(plant_bus), True, cycles)
        thread = threading.Thread(target=plant.run, daemon=True)
        thread.start()
        records: list[dict] = []
        outcome = control(sc, CanLink.wrap(controller_bus), True, cycles, threading.Event(), on_cycle=records.append)
        thread.join(10.0)
        while (msg := spy.recv(0.0)) is not None:  # the virtual bus kept every frame for the spy
            frames.append(msg)
    assert not thread.is_alive()
    return outcome, plant, records, frames


@pytest.mark.parametrize("keys", [STATUS_KEYS, ""], ids=["safe flag signals", "no safe flag"])
def test_a_lockstep_run_entering_safe_has_its_safe_commands_accepted_by_the_plant(tmp_path, monkeypatch, keys):
    sc = status_scenario(tmp_path, keys) if keys else load_scenario(E2E)
    outcome, plant, records, frames = lockstep_with_a_command_fault(sc, monkeypatch, f"user-safe-{bool(keys)}")
    modes = [r["mode"] for r in records]
    assert modes[:2] == ["RUN"] * 2 and modes[2:7] == ["SAFE"] * 5 and modes[7:] == ["RUN"] * 193
    assert outcome.stats.command_faults == 1 and outcome.stats.safe_cycles == 5
    assert abs(records[1]["u"]) > sc.hil.plausibility.per_sample("du_rate")  # the jump to the safe command: > du_rate x Ts
    stats = plant.port.decoder.stats
    # 200 commands answered states; a layout without ControllerStatus lets the plant, waiting up to
    # Ts for the last command's status, read the shutdown's safe command too
    assert stats["implausible"] == 0 and plant.stats.commands == (200 if keys else 201)
    assert stats["accepted"] == plant.stats.commands + plant.stats.statuses  # the plant reads ControllerStatus too
    # Else only what lockstep makes on a loaded machine: the first command before its copy
    # confirms the sequence (sync), copies answering a state re-sent after a slow cycle (stale,
    # or unexpected once the plant waits for the next state's answer).
    assert {k for k in REJECT_REASONS if stats[k]} <= {"sync", "stale", "unexpected"}, stats
    assert plant.stats.steps == 200
    applied = list(plant.applied)
    assert applied[2:7] == [0.0] * 5 and all(abs(a - r["u"]) <= half(TORQUE) for a, r in zip(applied[:2], records))
    sent = [bytes(m.data) for m in frames if m.arbitration_id == COMMAND_ID]
    commands = [d for i, d in enumerate(sent) if i == 0 or d != sent[i - 1]]  # no copies
    assert len(commands) == 201  # and the shutdown's safe command
    if keys:
        db = cantools.database.load_file(STATUS_DBC)
        flags = [db.decode_message(COMMAND_ID, d)["SafeCmd"] for d in commands]
        assert flags == [0, 0, 1, 1, 1, 1, 1] + [0] * 193 + [1]
    assert not any(m.arbitration_id == STATUS_ID for m in frames) or keys


def test_status_frames_of_a_user_dbc_run_decode_with_cantools_to_the_logged_mode_and_fault_estimate(tmp_path, monkeypatch):
    sc = status_scenario(tmp_path)
    _, _, records, frames = lockstep_with_a_command_fault(sc, monkeypatch, "user-status")
    db = cantools.database.load_file(STATUS_DBC)  # the DBC alone: no hil code in the decoding
    status = [db.decode_message(STATUS_ID, bytes(m.data)) for m in frames if m.arbitration_id == STATUS_ID]
    assert len(status) == len(records) + 1  # one per cycle, and STOPPED at the end
    assert [str(st["CtrlMode"]) for st in status] == [r["mode"] for r in records] + ["STOPPED"]
    est = np.array([st["FaultEst"] for st in status[:-1]])
    logged = np.array([r["fault_estimate"] for r in records])
    assert np.all(np.abs(logged) < 30) and np.max(np.abs(est - logged)) <= half(FAULT_EST)
    assert np.max(np.abs(logged)) > 0.1  # the estimate moves: the comparison means something
    assert [st["Overruns"] for st in status] == [0] * len(status)
