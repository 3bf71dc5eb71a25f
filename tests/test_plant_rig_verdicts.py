"""``hil plant``'s verdicts on the controller at the other end, and what its summary says.

Exit 3 when the run covered no criterion's window (the outside C ECU, lockstep over slcan);
exit 4 when the bus went away (the ECU's SLCAN device killed mid-run); a controller that sends
commands but no ``ControllerStatus`` gets its fault-estimate criterion skipped with the reason,
the others judged; a plant that diverges ends the run with exit 1, the time and the state named
and the log complete; the start line says how long the plant waited for a controller started
late, and the bus-timestamp line of a host-stamped interface that there is no bus clock; a
port's drain reads past the frames python-can's software filter drops; a plant that wakes late
drives each interval with the newest command that arrived by its deadline, checked on the
plant's log against the commands it received (real time).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from hil.links.can.bus import open_bus, parse_bus_spec
from hil.links.can.codec import Encoder
from hil.links.can.port import CanPort
from hil.links.open import ACCEPTS
from hil.log.reader import read_log
from hil.scenario.config import load_scenario
from hil.scenario.criteria import SKIP_BEYOND_RUN, SKIP_NO_ESTIMATE
from hil.sim.plant import PlantDiverged
from hil.sim.simulate import build_plant
from hil.values import ActuatorCommand, PlantState
from tests.conftest import ROOT
from tests.netns_guard import require_private_netns
from tests.test_outside_controller import ENV, build_ecu, free_port, run_pair, start_ecu
from tests.test_plant_rig import SEC52, STALL_EVERY, STALL_TS, hil, pair
from tests.witness import Witness

RIG_CONTROLLER = str(ROOT / "tests" / "rig_controller.py")
STALLED_PLANT = str(ROOT / "tests" / "stalled_plant.py")
# The criteria of a 2 s lockstep run (200 steps at Ts 0.01): a window on y, one on x2 and the
# fault-estimate error, all within the run (the shipped ones start at 8 s).
SHORT_CRITERIA = (
    ("max_abs_y", 1.0, 2.0, 0.5),
    ("max_abs_x2", 0.0, 2.0, 5.0),
    ("max_abs_fault_error", 1.0, 2.0, 0.1),
)
SHORT_STEPS = 200
HOST_STAMPED_LINE = (
    "the interface stamps them on this host's clock: arrivals are the read times less each stamp's age "
    "(no bus clock to estimate)"
)


@pytest.fixture(scope="module")
def ecu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_ecu(tmp_path_factory)


def scenario(tmp_path: Path, name: str, run: dict[str, str] | None = None, hil_table: str = "",
             criteria: tuple[tuple[str, float, float, float], ...] | None = SHORT_CRITERIA) -> Path:  # fmt: skip
    """paper_sec5_2 with [run] keys replaced (``run``: key -> TOML value), ``hil_table`` as its
    [hil] table and ``criteria`` instead of the shipped ones (None: the shipped ones)."""
    head, crit = SEC52.read_text().split("# Pass criteria")
    for key, value in {"duration": "2.0", **(run or {})}.items():
        head, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value}  ", head, count=1)
        assert n == 1, key
    if criteria is not None:
        crit = "".join(f'[[criteria]]\nmetric = "{m}"\nstart = {s}\nend = {e}\nmax = {mx}\ncontroller = "anneftcs"\n\n'
                       for m, s, e, mx in criteria)  # fmt: skip
    else:
        crit = "# Pass criteria" + crit
    path = tmp_path / f"{name}.toml"
    path.write_text(head + crit + (f"\n[hil]\n{hil_table}\n" if hil_table else ""))
    return path


def rig_pair(tmp_path: Path, config: Path, *controller_options: str, plant_args: tuple[str, ...] = ("--lockstep",),
             control_args: tuple[str, ...] = ("--lockstep",)) -> dict[str, Any]:  # fmt: skip
    """``hil plant CONFIG`` over udp (logging to tmp/plant.mcap), then hil's controller altered by
    ``controller_options`` (tests/rig_controller.py) on the same bus; both reaped."""
    log = tmp_path / "plant.mcap"
    plant = hil("plant", str(config), "--bus", "udp", "--log", str(log), *plant_args)
    control = hil(*controller_options, "control", str(config), "--bus", "udp", "--no-log", *control_args,
                  script=RIG_CONTROLLER)  # fmt: skip
    try:
        out, err = plant.communicate(timeout=60)
        cout, cerr = control.communicate(timeout=30)
    finally:
        for p in (plant, control):
            p.kill()
            p.wait(timeout=10)
    assert control.returncode == 0, cout + cerr
    return {"code": plant.returncode, "stdout": out, "stderr": err, "log": log}


def criteria_of(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {c["criterion"]: c for c in summary["criteria"]}


# --------------------------------------------------------------------------------------
# exit codes 3 and 4


def test_hil_plant_exits_3_with_its_notice_when_the_run_covers_no_criterions_window(ecu, tmp_path):
    # 2 s in lockstep against the outside ECU: 200 steps judged, and all six criteria of
    # paper_sec5_2 lie beyond them (the first starts at 8 s); without --allow-skip, exit 3.
    port = free_port()
    r = run_pair(ecu, ("--slcan-listen", str(port), "--lockstep"),
                 ("paper_sec5_2", "--lockstep", "--duration", "2", "--bus", f"slcan:socket://127.0.0.1:{port}"),
                 tmp_path / "plant.mcap")  # fmt: skip
    assert r["code"] == 3, r["stdout"] + r["stderr"] + r["ecu_stderr"]
    assert r["stderr"].strip().splitlines()[-1] == (
        "hil: every criterion was skipped, nothing was checked: exit 3 (--allow-skip makes it 0)"
    )
    log = read_log(r["log"])
    assert log.complete
    summary = log.summary
    assert summary["plant"]["steps"] == summary["plant"]["fresh_steps"] == len(log.plant_steps) == 200
    assert len(summary["criteria"]) == 6
    assert all(c["skipped"] and c["reason"] == SKIP_BEYOND_RUN for c in summary["criteria"])
    assert summary["passed"] is False  # nothing failed, but nothing was judged: no verdict to pass
    assert summary["criteria_counts"] == {"total": 6, "judged": 0, "passed": 0, "failed": 0, "not_judged": 6}
    assert r["stdout"].count(f": {SKIP_BEYOND_RUN}") == 6
    assert r["ecu_code"] == 0 and r["ecu"]["steps"] == 200


def test_hil_plant_exits_4_when_the_slcan_device_goes_away_mid_run_with_summary_and_log(ecu, tmp_path):
    # The outside ECU is the SLCAN device (a TCP socket): killed once it has read the plant's
    # states for a while, every send and receive of the plant fails; after [hil]
    # bus_down_timeout (0.5 s) the run ends with exit 4, one error line, the summary saying so
    # and a complete log of the steps run before.
    config = scenario(
        tmp_path, "down", run={"duration": "30.0"}, hil_table="bus_down_timeout = 0.5", criteria=None
    )
    port = free_port()
    ctrl, _ = start_ecu(ecu, "--slcan-listen", str(port), "--lockstep")
    before = read_bytes(ctrl.pid)
    log = tmp_path / "plant.mcap"
    bus = f"slcan:socket://127.0.0.1:{port}"
    plant = hil("plant", str(config), "--lockstep", "--bus", bus, "--log", str(log))
    try:
        deadline = time.monotonic() + 60
        # 2000 bytes: about 90 SLCAN lines of 22 bytes, states and FaultTruth, some 45 steps
        while read_bytes(ctrl.pid) < before + 2000 and plant.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert plant.poll() is None, "the plant ended before the ECU went away"
        ctrl.kill()
        out, err = plant.communicate(timeout=60)
    finally:
        for p in (plant, ctrl):
            p.kill()
            p.wait(timeout=10)
    assert plant.returncode == 4, out + err
    errors = [line for line in err.splitlines() if line.startswith("hil: error:")]
    assert len(errors) == 1 and errors[0].startswith(f"hil: error: bus '{bus}' down for 0.5 s (")
    log_ = read_log(log)
    assert log_.complete, log_.warning
    summary = log_.summary
    # (down at least once: the socket may take one more write after the first failed, "up" again)
    assert summary["bus"]["ended_down"].startswith("down for 0.5 s (") and summary["bus"]["downs"] >= 1
    assert 40 <= summary["plant"]["steps"] == len(log_.plant_steps) < 3000
    assert f"run ended: bus {summary['bus']['ended_down']}" in out
    assert re.search(r"^bus faults: down \d+ time\(s\), \d+ failed sends/receives$", out, re.M), out
    assert all(c["skipped"] for c in summary["criteria"])  # the run ended before 8 s


def read_bytes(pid: int) -> int:
    """The bytes process ``pid`` has read so far (``rchar`` of /proc/PID/io)."""
    io = Path(f"/proc/{pid}/io").read_text()
    return int(next(line.split()[1] for line in io.splitlines() if line.startswith("rchar:")))


# --------------------------------------------------------------------------------------
# a controller without ControllerStatus frames


def test_a_controller_sending_no_controller_status_gets_the_fault_estimate_criterion_skipped_and_the_rest_judged(
    tmp_path,
):
    require_private_netns()
    r = rig_pair(tmp_path, scenario(tmp_path, "short"), "--no-status")
    assert r["code"] == 0, r["stdout"] + r["stderr"]
    log = read_log(r["log"])
    summary = log.summary
    crit = criteria_of(summary)
    fault = crit["max_abs_fault_error over [1, 2) s <= 0.1"]
    assert fault["skipped"] and fault["reason"] == SKIP_NO_ESTIMATE
    assert f"  SKIP  max_abs_fault_error over [1, 2) s  <= 0.1: {SKIP_NO_ESTIMATE}" in r["stdout"]
    # judged on the plant's truth, as in any lockstep run of hil's controller (hil sim --codec's figures)
    y, x2 = crit["max_abs_y over [1, 2) s <= 0.5"], crit["max_abs_x2 over [0, 2) s <= 5"]
    assert not y["skipped"] and y["passed"] and y["value"] == pytest.approx(0.019253, rel=1e-4)
    assert not x2["skipped"] and x2["passed"] and x2["value"] == pytest.approx(2.2326, rel=1e-4)
    st = summary["plant"]
    assert st["steps"] == st["fresh_steps"] == SHORT_STEPS and st["statuses"] == 0
    assert st["commands"] >= SHORT_STEPS  # (and the safe command of the controller's end, when read in time)
    assert "controller: " in r["stdout"] and ", 0 status frames received" in r["stdout"]
    assert len(log.plant_steps) == SHORT_STEPS
    assert not any("fault_estimate" in s or "controller_mode" in s for s in log.plant_steps)


# --------------------------------------------------------------------------------------
# a diverging plant


def test_a_plant_diverging_with_no_controller_exits_1_naming_time_and_state_with_the_log_complete(tmp_path):
    # plant_start = "immediate" and nobody answering: the safe command (u = 0) on every step;
    # from x0 = (3, 3) system21 integrates 77 periods, then G overflows in the 78th, at t = 0.77 s
    # (the same plant offline, below). The summary names that time and the state the step began
    # from, exactly as the offline plant says them; the log holds the 77 steps run.
    config = scenario(tmp_path, "runaway", run={"x0": "[3.0, 3.0]"}, hil_table='plant_start = "immediate"')
    offline = build_plant(load_scenario(config))
    for _ in range(77):
        offline.advance(0.0)
    x1, x2 = offline.x1, offline.x2
    with pytest.raises(PlantDiverged) as exc:
        offline.advance(0.0)
    expected = f"{exc.value}; the step began at x1 = {x1:.6g}, x2 = {x2:.6g}"
    assert expected.startswith("plant state diverged at t = 0.77 s (command u = 0): model 'system21': G(")
    log = tmp_path / "plant.mcap"
    r = subprocess.run([sys.executable, "-m", "hil", "plant", str(config), "--bus", "virtual", "--log", str(log)],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert [line for line in r.stderr.splitlines() if line.startswith("hil: error:")] == [
        f"hil: error: {expected}"
    ]
    assert f"run ended: {expected}" in r.stdout
    assert "steps: 77 run, 0 on a fresh command, 77 safe (0 after the start)" in r.stdout
    contents = read_log(log)
    assert contents.complete, contents.warning
    summary = contents.summary
    assert summary["diverged"] == expected and summary["passed"] is False
    steps = contents.plant_steps
    st = summary["plant"]
    assert st["steps"] == len(steps) == 77 and st["safe_steps"] == 77 and st["commands"] == 0
    assert [s["step"] for s in steps] == list(range(77)) and all(s["safe"] and s["u"] == 0.0 for s in steps)
    published = [f for f in contents.frames if f["kind"] == "plant_state"]
    assert len(published) == 78  # x0 and the state after each step run: the last one the step began from


# --------------------------------------------------------------------------------------
# the start line and the bus-timestamp line, in real time


@pytest.mark.timing
def test_the_start_line_says_the_plant_waited_at_least_as_long_as_the_controller_was_held_back(tmp_path):
    # hil control is started DELAY s after the plant's first state is on the bus: the plant held
    # x0 at least that long less one period (the answer's period is not counted), and published
    # one state per period held plus the first. The wait has no upper bound here (the
    # controller's own start adds to it, and a loaded machine more).
    require_private_netns()
    delay = 1.0
    ts = 0.01
    log = tmp_path / "plant.mcap"
    listener = open_bus(parse_bus_spec("udp"))
    plant = hil("plant", "paper_sec5_2", "--bus", "udp", "--duration", "1", "--allow-skip", "--log", str(log))
    control = None
    try:
        first = None
        end = time.monotonic() + 60
        while first is None and time.monotonic() < end and plant.poll() is None:
            msg = listener.recv(0.1)
            if msg is not None and msg.arbitration_id == 0x120:
                first = time.monotonic()
        assert first is not None, "the plant published no state"
        listener.shutdown()
        time.sleep(delay)
        control = hil("control", "paper_sec5_2", "--bus", "udp", "--duration", "3", "--no-log")
        out, err = plant.communicate(timeout=60)
        control.communicate(timeout=30)
    finally:
        listener.shutdown()
        for p in (plant, control):
            if p is not None:
                p.kill()
                p.wait(timeout=10)
    assert plant.returncode == 0, out + err
    st = read_log(log).summary["plant"]
    waited = st["waited_s"]
    assert waited >= delay - ts, (waited, out)
    contents = read_log(log)
    states = sum(1 for f in contents.frames if f["direction"] == "tx" and f["kind"] == "plant_state")
    # one x0 state a period held (the last of them the one answered: step 0's), then one after each
    # step but the last: counted in the log, not derived from the wait's length
    assert states == st["start_states"] + st["steps"] - 1 and len(contents.plant_steps) == st["steps"]
    assert st["steps"] == 100
    assert f"start: waited {waited:.3f} s for the controller ({st['start_states']} states published at t = 0 " \
           "before the first answer)" in out  # fmt: skip
    # udp (python-can udp_multicast) stamps frames on this host's wall clock: no bus clock, no offset
    [line] = [line for line in out.splitlines() if line.startswith("bus timestamps")]
    assert re.fullmatch(rf"bus timestamps \(host\): \d+ frames; {re.escape(HOST_STAMPED_LINE)}", line), line
    assert "offset" not in line and "ppm" not in line
    bt = read_log(log).summary["bus_timestamps"]
    assert bt["mode"] == "host" and bt["offset_s"] is None and bt["drift_ppm"] is None
    assert bt["steps"] == 0 and bt["last_step_s"] is None
    assert not any(e["kind"] == "bus_clock_step" for e in read_log(log).events)
    assert "offset" not in err
    assert bt["frames"] == int(line.split()[3]) > 0


# --------------------------------------------------------------------------------------
# a plant that wakes late, on its own log


def test_a_drain_reads_past_frames_the_bus_filter_drops_to_the_commands_queued_behind_them():
    # python-can's recv(0) gives up at the first frame its software filter drops (udp, virtual,
    # slcan: on udp a node's own frames come back to it). The plant's port, draining after a
    # late wake, must still find the commands queued behind such frames: 4 commands, each behind
    # a PlantState (an id the plant does not read), all 4 read by receive(0), in order; behind
    # more dropped frames than a drain reads past (64), the next receive(0) goes on from there.
    channel = "drain-past-filtered"
    other, bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        port = CanPort(bus, ACCEPTS["plant"])
        enc = Encoder()
        for k in range(4):
            other.send(enc.encode(PlantState(1.0, 0.0)).to_message())
            other.send(enc.encode(ActuatorCommand(0.5 * k, 0, k)).to_message())
        got = []
        while (r := port.receive(0.0)) is not None:
            got.append(r.value.cycle)
        assert got == [0, 1, 2, 3] and port.stats["accepted"] == 4
        for _ in range(100):
            other.send(enc.encode(PlantState(1.0, 0.0)).to_message())
        other.send(enc.encode(ActuatorCommand(2.0, 0, 4)).to_message())
        first, second = port.receive(0.0), port.receive(0.0)
        assert first is None and second is not None and second.value.cycle == 4
        assert port.received == 5  # the dropped frames are neither counted nor logged
    finally:
        other.shutdown()
        bus.shutdown()


@pytest.mark.timing
def test_each_step_of_a_stalling_plant_in_real_time_applies_the_newest_command_that_arrived_by_its_deadline(
    tmp_path,
):
    # tests/stalled_plant.py stalls 3 Ts after every 200th state (as tests/test_plant_rig.py's
    # real-time case) against hil control over udp. On the plant's log: for every step, the
    # command it applied is the newest accepted ActuatorCommand whose arrival is at or before
    # the step's deadline (its Cycle, its age), or none fresh and the step safe; late steps
    # included, whose commands were queued while the plant stalled.
    require_private_netns()
    with Witness(0.01) as w:
        r = pair(tmp_path, ("paper_sec5_2", "--duration", "4.5", "--allow-skip"), ("paper_sec5_2", "--duration", "5.5"),
                 script=STALLED_PLANT)  # fmt: skip
    pauses = w.pauses
    assert pauses is not None
    assert r["code"] == 0, r["stdout"] + r["stderr"]
    log = read_log(r["log"])
    dbc = cantools.database.load_string(log.attachments["hil.dbc"].decode(), "dbc")
    commands = [  # (arrival, Cycle) of every command the plant accepted, in the order it read them
        (f["arrival"], dbc.decode_message(0x121, bytes.fromhex(f["data"]))["Cycle"])
        for f in log.frames
        if f["direction"] == "rx" and f["kind"] == "actuator_command" and f.get("reject") is None
    ]
    assert [a for a, _ in commands] == sorted(a for a, _ in commands)
    steps = log.plant_steps
    assert len(steps) == log.summary["plant"]["steps"] == 450
    limit = 3 * 0.01  # command_timeout, 3 Ts
    checked = late = 0
    for s in steps:
        due = [c for c in commands if c[0] <= s["deadline"]]
        if not due or s["deadline"] - due[-1][0] > limit:
            assert s["safe"] and "command_cycle" not in s, s
            continue
        arrival, cycle = due[-1]
        assert s["command_cycle"] == cycle, (s, due[-3:])
        assert s["command_age"] == pytest.approx(s["deadline"] - arrival, abs=1e-9)
        checked += 1
        late += s["late"]
    stalls = 450 // STALL_EVERY
    assert late >= 2 * stalls, f"{pauses}\n{r['stdout']}"  # the stalls' late decisions, each checked
    assert checked >= 450 - 6 * pauses.long, (
        f"{pauses}\n{r['stdout']}"
    )  # safe steps: only where the machine paused
    print(
        f"stalled plant: {checked} steps checked ({late} late, stall {STALL_TS} Ts every {STALL_EVERY}); {pauses}"
    )
