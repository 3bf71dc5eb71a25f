"""The real SocketCAN path over vcan0: frame codec, lockstep closed loop, ``hil run`` CLI.

These tests need a ``vcan0`` interface. Where there is none they are skipped, except where
they are meant to run: under ``tests/vm/run-in-vm.sh`` (``HIL_IN_VM=1``), which boots a kernel
that has one, and when ``tests/run-all.sh`` runs them on a host that has a vcan0
(``HIL_REQUIRE_SOCKETCAN=1``); there a missing vcan0 is a failure. Run them with::

    tests/vm/run-in-vm.sh python3 -m pytest -q tests/test_socketcan.py
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hil.links.can.bus import parse_bus_spec
from hil.links.can.codec import (
    DEFAULT_DBC,
    FAULT_ESTIMATE_RESOLUTION,
    S_RESOLUTION,
    U_RESOLUTION,
    X_RESOLUTION,
    Decoder,
    Encoder,
)
from hil.links.can.layout import FrameIds
from hil.log.reader import read_log
from hil.nodes.runner import run_hil
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
from hil.values import MODES, ActuatorCommand, ControllerStatus, FaultTruth, PlantState
from tests.test_user_dbc import DATA, check_dump_matches_trace, check_realtime_dump

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
VCAN0 = Path("/sys/class/net/vcan0")
IN_VM = os.environ.get("HIL_IN_VM") == "1"
REQUIRED = IN_VM or os.environ.get("HIL_REQUIRE_SOCKETCAN") == "1"  # meant to run here: never skip
RECV_TIMEOUT = 10.0  # s; generous: under emulation the guest is slow


@pytest.fixture(autouse=True)
def require_vcan0() -> None:
    if VCAN0.exists():
        return
    if IN_VM:
        pytest.fail("HIL_IN_VM=1 but there is no vcan0 interface: the VM's vcan setup failed")
    if REQUIRED:
        pytest.fail("HIL_REQUIRE_SOCKETCAN=1 but there is no vcan0 interface here")
    pytest.skip("no vcan0 interface; run under tests/vm/run-in-vm.sh (or create vcan0 as root)")


def hil_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``python -m hil ARGS`` in ``cwd`` (its run logs land there), importing this checkout's hil."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return subprocess.run(
        [sys.executable, "-m", "hil", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def half(resolution: float) -> float:
    """Largest rounding error of a value sent at ``resolution`` (plus float noise)."""
    return resolution / 2 * (1 + 1e-9)


def frames_to_send() -> list[PlantState | ActuatorCommand | FaultTruth | ControllerStatus]:
    """20 frames of each kind (alive counters wrap), interleaved, with varied values."""
    values: list[PlantState | ActuatorCommand | FaultTruth | ControllerStatus] = []
    for i in range(20):
        sign = -1.0 if i % 2 else 1.0
        values.append(PlantState(sign * (0.123456789 + i), -sign * 1e-3 * i, safe=i % 5 == 0))
        values.append(ActuatorCommand(sign * 12.345678 * i, ack_alive=i % 16, cycle=i * 3500, safe=i == 7))
        values.append(FaultTruth(sign * 0.0314159 * i, step=i * 900_000))
        values.append(ControllerStatus(MODES[i % len(MODES)], sign * 0.271828 * i, -sign * 0.5 * i, i * 4000))
    return values


def check_value(sent, got) -> None:
    assert type(got) is type(sent)
    if isinstance(sent, PlantState):
        assert abs(got.x1 - sent.x1) <= half(X_RESOLUTION)
        assert abs(got.x2 - sent.x2) <= half(X_RESOLUTION)
        assert got.safe == sent.safe
    elif isinstance(sent, ActuatorCommand):
        assert abs(got.u - sent.u) <= half(U_RESOLUTION)
        assert (got.ack_alive, got.cycle, got.safe) == (sent.ack_alive, sent.cycle & 0xFFFF, sent.safe)
    elif isinstance(sent, FaultTruth):
        assert abs(got.f - sent.f) <= half(X_RESOLUTION)
        assert got.step == sent.step & 0xFFFFFF
    else:
        assert got.mode == sent.mode
        assert abs(got.fault_estimate - sent.fault_estimate) <= half(FAULT_ESTIMATE_RESOLUTION)
        assert abs(got.s - sent.s) <= half(S_RESOLUTION)
        assert got.overruns == min(sent.overruns, 0xFFFF)


def test_every_frame_kind_survives_socketcan_between_two_sockets() -> None:
    ids = FrameIds()
    encoder, decoder = Encoder(ids), Decoder(ids)
    values = frames_to_send()
    tx = can.Bus(interface="socketcan", channel="vcan0", fd=False)
    rx = can.Bus(interface="socketcan", channel="vcan0", fd=False)
    try:
        for value in values:
            frame = encoder.encode(value)
            tx.send(frame.to_message())
            msg = rx.recv(timeout=RECV_TIMEOUT)
            assert msg is not None, f"no frame on vcan0 within {RECV_TIMEOUT} s"
            assert msg.arbitration_id == frame.arbitration_id and not msg.is_extended_id
            assert msg.dlc == 8 and bytes(msg.data) == frame.data
            assert msg.channel == "vcan0"
            result = decoder.decode_message(msg)
            assert result.ok, result.reject
            assert result.kind == frame.kind and result.alive == frame.alive and result.lost == 0
            check_value(value, result.value)
        assert rx.recv(timeout=0.2) is None  # nothing extra (tx does not receive its own either)
        assert tx.recv(timeout=0.0) is None
    finally:
        tx.shutdown()
        rx.shutdown()
    assert len(values) == 80
    assert decoder.stats["accepted"] == 80
    assert decoder.rejected_total == 0 and decoder.stats["lost"] == 0


def test_lockstep_over_vcan0_is_bit_identical_to_the_codec_simulation() -> None:
    scenario = load_scenario(SEC52)
    # The default start timeout: it counts from the plant child saying it is ready, however
    # long its start takes under emulation.
    outcome, code = run_hil(
        scenario, parse_bus_spec("socketcan:vcan0"), lockstep=True, duration=5.0, keep_trace=True
    )
    assert code == 0
    assert outcome.stats.cycles == 500 and outcome.stats.stepped == 500
    assert outcome.stats.safe_cycles == 0 and not outcome.interrupted
    tr = outcome.trace
    assert len(tr) == 500
    sim = simulate(scenario, codec=True)
    assert len(sim) == 3000
    assert tr["u"].tobytes() == sim["u"][:500].tobytes()
    assert tr["x1"].tobytes() == sim["x1"][:500].tobytes()
    assert tr["t"].tobytes() == sim["t"][:500].tobytes()
    dec = outcome.port.decoder.stats
    assert dec["accepted"] == 1000  # PlantState + FaultTruth per cycle
    # The first state's first copy is held back until its second confirms the sequence. A
    # slow guest may answer a state after the plant's re-send interval: that copy is refused
    # as a repeat. Nothing else may be refused, nothing lost.
    assert dec["sync"] == 1
    assert outcome.port.decoder.rejected_total == dec["stale"] + 1 and dec["lost"] == 0


def test_cli_run_with_auto_bus_picks_vcan0(tmp_path: Path) -> None:
    proc = hil_cli("run", str(SEC52), "--bus", "auto", "--lockstep", "--duration", "2", cwd=tmp_path)
    assert proc.returncode == 3, proc.stdout + proc.stderr  # 3: every criterion skipped
    assert "no vcan0" not in proc.stderr
    assert "cycles: 200 run, 200 with a fresh state, 0 overrun (skipped), 0 in SAFE" in proc.stdout
    frames = re.search(
        r"frames: sent (\d+), received (\d+) \(accepted 400, lost 0, rejected (.*); 1 held back while "
        r"synchronising\)",
        proc.stdout,
    )
    assert frames is not None, proc.stdout
    # The first state and the first command go out twice (the copy confirms the sequence).
    # Under a loaded guest the plant may re-send a state whose answer is late (each copy
    # refused as stale, and answered again); nothing else.
    resent = int(re.search(r"(\d+) re-sends", proc.stderr).group(1))  # type: ignore[union-attr]
    assert frames.group(3) == (f"stale {resent}" if resent else "0")
    assert int(frames.group(2)) == 401 + resent and int(frames.group(1)) == 403 + resent
    assert proc.stdout.count("SKIP") == 6  # every criterion window lies beyond 2 s


def test_cli_run_on_a_missing_interface_gives_one_line_error_and_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    # In this process: an interpreter start costs the emulated guest more than 10 s.
    from hil.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", str(SEC52), "--bus", "socketcan:vcan9"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith("hil: error:") and "no network interface 'vcan9'" in err[0]


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if REQUIRED:
            pytest.fail(f"{name} (can-utils) is not installed: .ci/run installs it")
        pytest.skip(f"{name} (can-utils) is not installed")
    return path


def test_lockstep_over_vcan0_flooded_by_cangen_stays_bit_identical_and_candump_sees_our_frames(tmp_path):
    """can-utils' cangen floods the state and command ids with random frames (100 per second
    each, from before the run starts) while a lockstep run goes on; candump records the
    controller's status frames, which cantools decodes from the DBC alone (no hil code).

    The emulated guest reads a few hundred frames per second: at 200 per second each a
    lockstep cycle took 0.9-1.4 s there (the genuine frames queue behind the flood, see the
    README), at 100 a few ms on a quiet day (the 200 cycles in 0.96 s, 20 s for the whole test
    with both interpreters' start-up), 0.3 s on a loaded one. The plant's patience
    is 10 s here (``max_resends``), so that the guest's speed decides nothing."""
    cangen, candump = _tool("cangen"), _tool("candump")
    scenario = tmp_path / "patient.toml"
    scenario.write_text(SEC52.read_text() + "\n[hil]\nmax_resends = 200  # 10 s at the 0.05 s re-send interval\n")
    floods = [
        subprocess.Popen([cangen, "vcan0", "-I", can_id, "-L", "8", "-D", "r", "-g", "10"])
        for can_id in ("120", "121")
    ]
    dump = subprocess.Popen([candump, "-L", "vcan0,123:7FF"], stdout=subprocess.PIPE, text=True)
    log = tmp_path / "flood.mcap"
    try:
        proc = hil_cli(
            "run", str(scenario), "--bus", "socketcan:vcan0", "--lockstep", "--duration", "2",
            "--allow-skip", "--log", str(log), cwd=tmp_path,
        )  # fmt: skip
    finally:
        for p in (*floods, dump):
            p.terminate()
        dumped = dump.communicate(timeout=30)[0]
        for p in floods:
            p.wait(timeout=30)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "cycles: 200 run, 200 with a fresh state, 0 overrun (skipped), 0 in SAFE" in proc.stdout
    contents = read_log(log)
    sim = simulate(load_scenario(SEC52), codec=True)
    u = np.array([c["u"] for c in contents.cycles])
    assert u.tobytes() == sim["u"][:200].tobytes()
    rx = [f for f in contents.frames if f["direction"] == "rx" and f["id"] == 0x120]
    # The flood reached the controller at about cangen's rate (100 frames/s) for as long as its
    # bus was open, which depends on the guest's speed (a fixed > 100 failed once the plant
    # child became a fork: 94 in a shorter run).
    flood = [f for f in rx if f.get("reject") == "bad_crc"]
    span = flood[-1]["wall_time"] - flood[0]["wall_time"] if flood else 0.0
    assert len(flood) >= 20 and len(flood) / span >= 25, (len(flood), span)
    # ... and the plant, at the rate it reached the controller while the cycles ran (both ids
    # are flooded alike; how long the 200 cycles take depends on the guest's speed: CI saw the
    # plant reject exactly 100 on a quiet day; here 0.96 s of cycles saw 91 at the controller
    # and 103 at the plant).
    first, last = contents.cycles[0]["wall_time"], contents.cycles[-1]["wall_time"]
    flood_during_run = sum(1 for f in rx if f.get("reject") and first <= f["wall_time"] <= last)
    plant = re.search(r"(\d+) frames rejected", proc.stderr)
    assert plant is not None and flood_during_run >= 10, (flood_during_run, proc.stderr)
    assert int(plant.group(1)) >= flood_during_run // 2, (flood_during_run, proc.stderr)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    modes = []
    for line in dumped.splitlines():  # "(1700000000.000000) vcan0 123#0910000000000000"
        can_id, _, data = line.split()[2].partition("#")
        assert can_id == "123"
        modes.append(str(db.decode_message(0x123, bytes.fromhex(data))["Mode"]))
    assert modes.count("RUN") == 200 and modes[-1] == "STOPPED"


@pytest.mark.parametrize(
    "scenario, lockstep", [("actuator_e2e.toml", True), ("actuator.toml", False)], ids=["lockstep-e2e", "realtime-none"]
)
def test_a_user_dbc_run_over_vcan0_recorded_by_candump_decodes_with_cantools_to_the_logged_values(
    tmp_path: Path, scenario: str, lockstep: bool
) -> None:
    """A run on a user DBC (tests/data: extended state id, Motorola signals, offsets) over
    vcan0, in lockstep (e2e = "hil") and real time (e2e = "none"); candump records every
    frame, cantools decodes them from the user DBC alone (no hil code), and they match the
    log's x1, x2 and u within the signals' resolution."""
    candump = _tool("candump")
    path = DATA / scenario
    if not lockstep:
        # The emulated guest cannot keep a real-time loop at Ts = 0.01 s: 0.05 s, as elsewhere.
        text = path.read_text().replace('file = "actuator.dbc"', f'file = "{DATA / "actuator.dbc"}"')
        for old, new in (("ts = 0.01 ", "ts = 0.05 "), ("substeps = 10 ", "substeps = 50 ")):
            assert old in text
            text = text.replace(old, new)
        # No [hil.plausibility] of its own: the change limits are per second (dx2_rate, ...),
        # so the defaults hold at five times the period as they do at Ts = 0.01.
        path = tmp_path / scenario
        path.write_text(text)
    # Into a file, not a pipe nobody reads during the run (candump would block on a full pipe
    # and its socket drop frames), with a large socket buffer for a descheduled candump.
    dump_file = tmp_path / "candump.log"
    with open(dump_file, "w") as out:
        dump = subprocess.Popen([candump, "-L", "-r", "16777216", "vcan0"], stdout=out, text=True)
    log = tmp_path / "user.mcap"
    try:
        proc = hil_cli(
            "run", str(path), "--bus", "socketcan:vcan0",
            # lockstep: 400 cycles (the criteria beyond 4 s skip); real time: 200 at Ts = 0.05 s
            *(["--lockstep", "--duration", "4", "--allow-skip"] if lockstep else ["--duration", "10"]),
            "--log", str(log), cwd=tmp_path,
        )  # fmt: skip
    finally:
        dump.terminate()
        dump.wait(timeout=30)
    dumped = dump_file.read_text()
    # Real time in an emulated guest may miss a deadline and so a criterion (exit 1); what
    # is on the bus must match the log all the same.
    assert proc.returncode in ((0,) if lockstep else (0, 1)), proc.stdout + proc.stderr
    frames = []
    for line in dumped.splitlines():  # "(1700000000.000000) vcan0 10FF1020#0123456789AB"
        can_id, _, data = line.split()[2].partition("#")
        frames.append((int(can_id, 16), bytes.fromhex(data)))
    contents = read_log(log)
    dbc = DATA / ("actuator_e2e.dbc" if lockstep else "actuator.dbc")
    if lockstep:
        cycles = contents.cycles
        assert len(cycles) == 400
        trace = {k: np.array([c[k] for c in cycles]) for k in ("x1", "x2", "u")}
        check_dump_matches_trace(frames, dbc, trace)
    else:
        check_realtime_dump(frames, dbc, contents.cycles, min_stepped=150)  # of 200 cycles


# ------------------------------------------------------------------ bus faults

BUS_FAULT_TS = 0.05  # the emulated guest cannot keep a real-time loop at 0.01 s
BUS_DOWN_TIMEOUT = 3.0


def bus_fault_scenario(tmp_path: Path) -> Path:
    """Sec. 5.2 in real time at Ts = 0.05 s for 20 s, with criteria a SAFE gap cannot break."""
    text = SEC52.read_text().split("# Pass criteria")[0]
    for old, new in (("duration = 30.0", "duration = 20.0"), ("ts = 0.01 ", "ts = 0.05 "), ("substeps = 10 ", "substeps = 50 ")):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    text += f"""
[[criteria]]
metric = "max_abs_x2"
start = 0.0
end = 20.0
max = 5.0
controller = "anneftcs"

[[criteria]]
metric = "max_abs_y"
start = 15.0
end = 20.0
max = 0.5
controller = "anneftcs"

[hil]
bus_down_timeout = {BUS_DOWN_TIMEOUT}
"""
    path = tmp_path / "ts05.toml"
    path.write_text(text)
    return path


def _link(state: str) -> None:
    subprocess.run(["ip", "link", "set", "vcan0", state], check=True, timeout=30)


def _after_status_frames(count: int, proc: subprocess.Popen[str]) -> None:
    """Block until ``count`` ControllerStatus frames went by on vcan0 (the loop runs); a run that
    ended before fails it (a hang is pytest-timeout's)."""
    bus = can.Bus(interface="socketcan", channel="vcan0", can_filters=[{"can_id": 0x123, "can_mask": 0x7FF}])
    try:
        seen = 0
        while seen < count:
            assert proc.poll() is None, f"the run ended (exit {proc.returncode}) after {seen} status frames on vcan0"
            if bus.recv(1.0) is not None:
                seen += 1
    finally:
        bus.shutdown()


@dataclass
class FaultRun:
    code: int
    stdout: str
    stderr: str
    down_at: float  # time.monotonic() just before ip link set vcan0 down
    up_at: float | None  # and just before ip link set vcan0 up (None: down for good)
    ended: float  # and of the process having ended
    log: Path


def _bus_fault_run(tmp_path: Path, down_for: float | None) -> FaultRun:
    """``hil run`` of the Ts = 0.05 scenario; 5 s into its loop vcan0 goes down for ``down_for``
    s (None: for good)."""
    import time

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", str(bus_fault_scenario(tmp_path)), "--bus", "socketcan:vcan0", "--log", str(log)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    said: list[str] = []  # stderr, read as it comes: the link stays down until both ends said so
    reader = threading.Thread(target=lambda: said.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        _after_status_frames(100, proc)
        down_at, up_at = time.monotonic(), None
        _link("down")
        if down_for is not None:
            time.sleep(down_for)
            # Under emulation on a loaded host a process may not run at all for half a second:
            # the link comes up once the controller and the plant both met it down (a run that
            # ended before fails here; a hang is pytest-timeout's).
            while not all(any(f"{who}: warning: bus down" in s for s in said) for who in ("hil", "hil plant")):
                assert proc.poll() is None, "".join(said)
                time.sleep(0.05)
            up_at = time.monotonic()
            _link("up")
        proc.wait(timeout=300)  # its stdout is the summary: far less than a pipe holds
        out = proc.stdout.read()
        reader.join(30)
        err = "".join(said)
        ended = time.monotonic()
    finally:
        _link("up")  # the next tests need vcan0
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert "Traceback" not in err, err
    return FaultRun(proc.returncode, out, err, down_at, up_at, ended, log)


def test_realtime_run_over_vcan0_rides_out_the_link_down_for_half_a_second_safe_then_run_again(tmp_path):
    run = _bus_fault_run(tmp_path, 0.5)
    assert run.code == 0, run.stdout + run.stderr
    assert "bus faults: down 1 time(s)" in run.stdout
    for who in ("hil", "hil plant"):  # both ends say it as it happens
        assert f"{who}: warning: bus down:" in run.stderr and f"{who}: warning: bus up again" in run.stderr
    contents = read_log(run.log)
    assert contents.complete and contents.summary is not None
    events = contents.events
    downs = [e for e in events if e["kind"] == "bus_down"]
    ups = [e for e in events if e["kind"] == "bus_up"]
    assert len(downs) == 1 and len(ups) == 1, events
    assert "Network is down" in downs[0]["message"]
    t_down, t_up = downs[0]["mono_time"], ups[0]["mono_time"]
    # In order on one clock (CLOCK_MONOTONIC, the node's and this process's): the link put down,
    # the controller meeting it down, the link put up (once both ends said so), the controller
    # meeting it up. How long each took is the machine's (an emulated guest's) business.
    assert run.up_at is not None and run.down_at <= t_down < run.up_at <= t_up, (run, t_down, t_up)
    cycles = contents.cycles
    after = [c for c in cycles if c["deadline"] > t_down]
    first_safe = next(i for i, c in enumerate(after) if c["mode"] == "SAFE")
    # SAFE in the 3rd cycle without a fresh state (the watchdog: newest state > 3 Ts old)
    assert sum(1 for c in after[: first_safe + 1] if not c["stepped"]) <= 3, after[: first_safe + 1]
    # RUN again once the link is back: from 1 s after it on, nearly every cycle (the guest's
    # emulated CPU may lose a last state to the plant's exit: CI saw the final cycle SAFE)
    settled = [c["mode"] for c in cycles if c["deadline"] > t_up + 1.0]
    assert len(settled) >= 20 and settled.count("RUN") >= 0.9 * len(settled), settled
    bus = contents.summary["bus"]
    assert bus["downs"] == 1 and bus["errors"] >= 2 and bus["ended_down"] is None


def test_realtime_run_over_vcan0_down_for_good_ends_within_bus_down_timeout_with_exit_4(tmp_path):
    run = _bus_fault_run(tmp_path, None)
    assert run.code == 4, run.stdout + run.stderr  # by itself: a run that never ends is proc.wait's timeout
    errors = [line for line in run.stderr.splitlines() if line.startswith("hil: error:")]
    m = re.fullmatch(
        r"hil: error: bus 'socketcan:vcan0' down for (\d+\.\d) s \(\w+ failed: .*Network is down"
        r".*\); the run ended with the safe command unsent",
        errors[0] if len(errors) == 1 else "",
    )
    assert m is not None, run.stderr
    assert float(m.group(1)) >= BUS_DOWN_TIMEOUT, errors[0]  # never early, on the node's clock
    assert "run ended: bus down for" in run.stdout  # the summary is printed
    contents = read_log(run.log)
    assert contents.complete and contents.summary is not None
    bus = contents.summary["bus"]
    assert bus["ended_down"].startswith(f"down for {BUS_DOWN_TIMEOUT:.1f} s (")
    assert bus["ended_down"].endswith("the run ended with the safe command unsent")
    (limit,) = [e for e in contents.events if e["kind"] == "bus_down_timeout"]
    (down,) = [e for e in contents.events if e["kind"] == "bus_down"]
    # In order on one clock: the link put down, the controller meeting it down, the limit, the
    # run's end; the limit never early; and the first check past the limit ends the run: at most
    # one cycle woke after it (the check is the loop's, before each cycle). How late the guest's
    # loop ran is the machine's business.
    assert run.down_at <= down["mono_time"] < limit["mono_time"] <= run.ended
    assert limit["mono_time"] - down["mono_time"] > BUS_DOWN_TIMEOUT
    due = down["mono_time"] + BUS_DOWN_TIMEOUT
    assert len([c for c in contents.cycles if c["wake"] > due]) <= 1, [c["cycle"] for c in contents.cycles if c["wake"] > due]


def test_the_sil_firmware_on_raw_socketcan_is_the_ecu_hil_plant_drives_in_lockstep_with_hil_sims_figure(
    tmp_path: Path,
) -> None:
    """``hil-fw-sil --socketcan vcan0``: the firmware node on a CAN bus as an ECU would be (no
    SLCAN), ``hil plant --bus socketcan:vcan0 --lockstep`` as the rig. The program is built on the
    host before the guest starts (tests/run-all.sh): the guest sees the checkout read-only."""
    from hil.firmware.program import ensure_program

    program = ensure_program()  # in the guest: built already, on a host with vcan0: built here if stale
    fw = subprocess.Popen([str(program), "--socketcan", "vcan0", "--lockstep", "--scenario", "paper_sec5_2"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert fw.stdout is not None and fw.stdout.readline().strip() == "hil-fw-sil: socketcan on vcan0"
        log = tmp_path / "plant.mcap"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
        plant = subprocess.run([sys.executable, "-m", "hil", "plant", "paper_sec5_2", "--bus", "socketcan:vcan0",
                                "--lockstep", "--duration", "10", "--allow-skip", "--log", str(log)], cwd=tmp_path,
                               env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    finally:
        fw.send_signal(signal.SIGTERM)
        _, err = fw.communicate(timeout=30)
    assert plant.returncode == 0, plant.stdout + plant.stderr
    assert fw.returncode == 0, err
    m = re.search(r"states accepted (\d+).*?refused (\d+):.*?steps (\d+) .*?SAFE entries (\d+).*?end: stopped "
                  r"\(SIGTERM\)", err)  # fmt: skip
    assert m is not None, err
    assert (int(m[1]), int(m[2]), int(m[4])) == (1000, 0, 0) and int(m[3]) == 1000, err
    summary = read_log(log).summary
    assert summary is not None and summary["plant"]["safe_steps"] == 0
    (judged,) = [c for c in summary["criteria"] if not c["skipped"]]
    # the figure of hil sim --codec and of the SIL over slcan: the same commands, byte for byte
    assert judged["passed"] and judged["value"] == pytest.approx(0.00012365, rel=1e-4), judged
    assert summary["criteria_counts"] == {"total": 6, "judged": 1, "passed": 1, "failed": 0, "not_judged": 5}
    assert "6 criteria: 1 judged, 1 passed, 0 failed, 5 not judged" in plant.stdout.splitlines(), plant.stdout
