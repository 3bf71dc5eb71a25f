"""``hil plant`` as the rig for a controller hil did not write (issue 24).

The plant never ignores a command that arrived in time: a plant made to wake late (a stall of
3 Ts after every 200th state) still drives each interval with the newest command that arrived
by its deadline, on a simulated clock (``World``, deterministic) and in real time (a plant
process that stalls, against ``hil control`` over udp). Then the rig's own behaviour: it waits
for the controller and gives up after ``start_timeout`` with exit 1; a controller that stops
mid-run leaves safe steps counted, the run judged and the log complete; the plant's log is
strict, is served live to a Foxglove client no one here wrote, and ``hil report`` renders it.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hil.links.can.port import CanPort
from hil.links.open import ACCEPTS, receive_settings
from hil.log.reader import read_log
from hil.log.recorder import TOPIC_PLANT_STEP
from hil.nodes.controller import ControllerNode
from hil.nodes.options import PlantOptions
from hil.nodes.plant import PlantNode
from hil.nodes.runner import controller_options, from_settings
from hil.scenario.config import load_scenario
from hil.sim.simulate import build_plant
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns
from tests.test_bus_timestamps import AdapterClock, SimBus, SimClock, World
from tests.witness import Witness

SEC52 = CONFIGS / "paper_sec5_2.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
STALL_EVERY = 200  # states
STALL_TS = 3  # periods the plant's loop stalls for, right after publishing the state


def stalled_publish(node: PlantNode, block: Any) -> None:
    """Make ``node`` stall ``STALL_TS`` periods after every ``STALL_EVERY``-th state it
    publishes: its next decisions then come late, with the commands answering that state
    queued in its port (``block(seconds)`` waits on the node's clock)."""
    publish = node._publish

    def stalled(truth: bool = True):
        sent = publish(truth)
        if truth and node.plant.k % STALL_EVERY == STALL_EVERY - 1:
            block(STALL_TS * node.opt.ts)
        return sent

    node._publish = stalled  # type: ignore[method-assign]


def stalled_loop(steps: int = 2000) -> tuple[PlantNode, list[dict[str, Any]], dict[int, float], ControllerNode]:
    """The plant (stalling, see ``stalled_publish``) and the controller on one simulated clock."""
    scenario = load_scenario(SEC52)
    h, ts = scenario.hil, scenario.ts
    world = World()
    peers: list[SimBus] = []
    pbus = SimBus(world, AdapterClock(), peers, seed=1)
    cbus = SimBus(world, AdapterClock(), peers, seed=2)
    peers += [pbus, cbus]

    def port(bus: SimBus, role: str) -> CanPort:
        return CanPort(
            bus, ACCEPTS[role], ids=h.frame_ids(), clock=world.now, dbc_path=h.layout,
            receive=receive_settings(scenario, False, ACCEPTS[role]), timestamps="bus",
        )  # fmt: skip  (the adapter's stamps from the first frame: the arrivals, as SocketCAN's kernel gives)

    records: list[dict[str, Any]] = []
    popts = PlantOptions(ts=ts, steps=steps, **from_settings(h, PlantOptions))
    plant = PlantNode(build_plant(scenario), port(pbus, "plant"), popts, clock=SimClock(world), on_step=records.append)  # type: ignore[arg-type]
    stalled_publish(plant, lambda s: world.block(world.t + s))
    sent: dict[int, float] = {}  # the controller's command of each cycle (its Cycle field)
    node = ControllerNode(
        scenario.build_controller(), port(cbus, "controller"), controller_options(scenario, False, steps + 5),
        clock=SimClock(world), on_cycle=lambda r: sent.__setitem__(r["cycle"] & 0xFFFF, r["u"]),  # type: ignore[arg-type]
    )  # fmt: skip
    def run_plant() -> None:
        try:
            plant.run()
        finally:
            node.stop.set()

    world.spawn("plant", run_plant)
    world.spawn("controller", node.run)
    try:
        world.run()
    finally:
        for bus in peers:
            bus.shutdown()
    return plant, records, sent, node


def test_a_plant_stalling_3_ts_every_200_steps_applies_the_queued_commands_and_never_goes_safe():
    steps = 2100
    plant, records, sent, node = stalled_loop(steps)
    popts, ts = plant.opt, plant.opt.ts
    st = plant.stats
    stalls = steps // STALL_EVERY  # after states 199, 399, ..., 1999
    assert st.steps == steps == len(records)
    assert st.safe_steps == 0 and st.safe_after_start == 0
    # Each stall makes the three decisions whose deadlines passed during it late; two of them
    # (more than half a period late) count as late, and each takes a command that was queued.
    late = [r for r in records if r["late"]]
    assert st.late_steps == len(late) == 2 * stalls
    assert st.queued_taken >= 2 * stalls
    assert node.stats.safe_cycles == 0
    # Every interval was driven by a command that arrived by its deadline, the newest: the one
    # the controller computed on the state before it (its Cycle field k: state k), never older.
    for r in records:
        assert not r["safe"] and r["command_age"] <= popts.command_age_limit
        assert r["u"] == r["command_u"] == pytest.approx(sent[r["command_cycle"]], abs=0.5e-4 + 1e-12)  # the frame's 1e-4 scale
    for r in late:
        assert r["command_age"] <= ts
    # The late decisions took commands in order, each newer than the last.
    cycles = [r["command_cycle"] for r in records]
    assert all(b > a for a, b in itertools.pairwise(cycles))


def test_without_the_drain_the_same_stall_puts_the_plant_in_safe(monkeypatch):
    # The mutation the test above exists for: the queued commands left unread on a late wake
    # (the plant): a catch-up decision then judges the command read before the stall,
    # older than command_timeout at its deadline, and the plant applies its safe command.
    monkeypatch.setattr(PlantNode, "_drain", lambda self: None)
    plant, records, _, _ = stalled_loop(1000)
    safe = [r["step"] for r in records if r["safe"]]
    assert plant.stats.safe_after_start == len(safe) >= 3  # of the 4 stalls before step 1000
    assert all(k % STALL_EVERY in (0, 1) for k in safe)  # a catch-up decision of a stall, each


# --------------------------------------------------------------------------------------
# the rig in real time: hil plant against a controller over udp (the private namespace)


def hil(*args: str, script: str | None = None) -> subprocess.Popen[str]:
    head = [sys.executable, script] if script else [sys.executable, "-m", "hil"]
    return subprocess.Popen([*head, *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def pair(tmp_path: Path, plant_args: tuple[str, ...], control_args: tuple[str, ...] | None, script: str | None = None,
         timeout: float = 120.0) -> dict[str, Any]:  # fmt: skip
    """``hil plant`` (logging to tmp/plant.mcap) and, unless None, ``hil control`` started after it."""
    log = tmp_path / "plant.mcap"
    plant = hil("plant", *plant_args, "--bus", "udp", "--log", str(log), script=script)
    control = hil("control", *control_args, "--bus", "udp", "--no-log") if control_args is not None else None
    try:
        out, err = plant.communicate(timeout=timeout)
        cout = control.communicate(timeout=30)[0] if control is not None else ""
    finally:
        for p in (plant, control):
            if p is not None:
                p.kill()
    return {"code": plant.returncode, "stdout": out, "stderr": err, "log": log, "control": cout}


@pytest.mark.timing
def test_a_plant_process_stalling_3_ts_every_200_steps_in_real_time_applies_the_queued_commands(tmp_path):
    require_private_netns()
    with Witness(0.01) as w:
        r = pair(tmp_path, ("paper_sec5_2", "--duration", "6", "--allow-skip"), ("paper_sec5_2", "--duration", "7"),
                 script=str(ROOT / "tests" / "stalled_plant.py"))  # fmt: skip
    pauses = w.pauses
    assert pauses is not None
    assert r["code"] == 0, r["stdout"] + r["stderr"]
    log = read_log(r["log"])
    steps = log.plant_steps
    st = log.summary["plant"]
    assert len(steps) == st["steps"] == 600
    stalls = 600 // STALL_EVERY
    late = [s for s in steps if s["late"]]
    # The stalls' late decisions (two each, the last stall's at the run's end too) and any the
    # machine's pauses added; every one of them drove its interval with a command that arrived
    # by its deadline: none of them safe, whatever the load.
    assert len(late) >= 2 * stalls - 1, f"{pauses}\n{r['stdout']}"
    assert st["queued_taken"] >= stalls - 1, r["stdout"]  # the last stall, after state 599, ends the run
    assert not any(s["safe"] for s in late), [s for s in late if s["safe"]][:3]
    assert all(s["command_age"] <= 0.03 for s in late)
    # Safe steps at all: only where the machine held a process back for over 2 Ts (the witness,
    # not hil, says how often); a quiet machine has none.
    assert st["safe_after_start"] <= 6 * pauses.long, f"{pauses}\n{r['stdout']}"
    print(f"stalled plant: {st['late_steps']} late, {st['queued_taken']} taken from the queue, "
          f"{st['safe_after_start']} safe; {pauses}")  # fmt: skip


def test_without_a_controller_hil_plant_waits_start_timeout_then_exits_1_with_one_line(tmp_path):
    require_private_netns()
    config = tmp_path / "impatient.toml"
    config.write_text(SEC52.read_text() + '\n[hil]\nstart_timeout = 1.0\n')
    r = pair(tmp_path, (str(config),), None)
    assert r["code"] == 1, r["stdout"] + r["stderr"]
    errors = [line for line in r["stderr"].splitlines() if line.startswith("hil: error:")]
    assert len(errors) == 1
    assert "no controller answered within 1 s ([hil] start_timeout)" in errors[0]
    assert "waited for a valid ActuatorCommand while publishing x0 every 0.01 s" in errors[0]
    log = read_log(r["log"])
    assert log.complete and log.summary["controller_absent"] == errors[0].removeprefix("hil: error: ")
    assert log.plant_steps == [] and log.summary["plant"]["steps"] == 0
    # x0 went out every Ts for the second: 100 states (give or take the wake-up), no fault truth after the first
    sent = [f for f in log.frames if f["direction"] == "tx"]
    states = [f for f in sent if f["kind"] == "plant_state"]
    assert 95 <= len(states) <= 102 and sum(f["kind"] == "fault_truth" for f in sent) == 1


def test_a_controller_that_stops_mid_run_leaves_safe_steps_counted_the_run_judged_and_the_log_complete(tmp_path):
    require_private_netns()
    r = pair(tmp_path, ("paper_sec5_2", "--duration", "10"), ("paper_sec5_2", "--duration", "5"))
    log = read_log(r["log"])
    assert log.complete, log.warning
    st = log.summary["plant"]
    # The controller answered until about 5 s after the start: from 3 Ts after its last
    # command on, every step is safe, to the end of the run (or until the plant diverged).
    decided = len(log.plant_steps)
    assert decided == st["steps"]
    safe = [s["step"] for s in log.plant_steps if s["safe"]]
    assert st["safe_after_start"] == len(safe) >= decided - 520
    assert safe == list(range(safe[0], decided)) and 480 <= safe[0] <= 520
    # judged: y over [8, 10) after 3 s on the safe command fails (or the plant diverged first,
    # which ends the run with the time and the state named): exit 1 either way
    assert r["code"] == 1, r["stdout"] + r["stderr"]
    if log.summary["diverged"]:
        assert "run ended: plant state diverged at t = " in r["stdout"]
        assert "the step began at x1 = " in log.summary["diverged"]
    else:
        [y] = [c for c in log.summary["criteria"] if c["criterion"].startswith("max_abs_y over [8, 10)")]
        assert not y["skipped"] and not y["passed"] and y["value"] > 0.05
        assert "  FAIL  max_abs_y over [8, 10) s" in r["stdout"]
        # the other five windows lie beyond the 10 s: not judged, so neither passed nor failed
        assert "6 criteria: 1 judged, 0 passed, 1 failed, 5 not judged" in r["stdout"].splitlines()


def first_answer(log: Path) -> tuple[float, float]:
    """(t, x1) of the first cycle of a controller's log that used a state."""
    return next((c["t"], c["x1"]) for c in read_log(log).cycles if c.get("stepped"))


def rms_y(log: Path) -> float:
    [c] = [c for c in read_log(log).summary["criteria"] if c["criterion"].startswith("rms_y over [22, 30)")]
    assert not c["skipped"]
    return c["value"]


@pytest.mark.timing
def test_hil_run_in_real_time_waits_for_the_controller_and_matches_lockstep_at_ts_0_05(tmp_path):
    """The issue's start: with plant_start = "wait" (the default) the first command answers
    x1 = 1.0 at t = 0, as in lockstep, and RMS y over [22, 30) is lockstep's within 2 %; with
    "immediate" the plant integrates an uncontrolled period first (x1 = 0.955 at t = 0.05)."""
    require_private_netns()
    slow = tmp_path / "ts005.toml"
    slow.write_text(SEC52.read_text().replace("ts = 0.01 ", "ts = 0.05 "))
    immediate = tmp_path / "ts005_immediate.toml"
    immediate.write_text(slow.read_text() + '\n[hil]\nplant_start = "immediate"\n')
    logs = {}
    for name, config, extra in (("lockstep", slow, ("--lockstep",)), ("wait", slow, ()),
                                ("immediate", immediate, ("--duration", "2"))):  # fmt: skip
        logs[name] = tmp_path / f"{name}.mcap"
        proc = subprocess.run(
            [sys.executable, "-m", "hil", "run", str(config), "--bus", "udp", "--log", str(logs[name]), *extra,
             "--allow-skip"], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert first_answer(logs["lockstep"]) == (0.0, 1.0)
    assert first_answer(logs["wait"]) == (0.0, 1.0)
    t, x1 = first_answer(logs["immediate"])
    assert t == pytest.approx(0.05) and x1 == pytest.approx(0.955, abs=1e-3)
    lock, wait = rms_y(logs["lockstep"]), rms_y(logs["wait"])
    assert abs(wait - lock) <= 0.02 * lock, (wait, lock)
    summary = read_log(logs["wait"]).summary
    assert summary["passed"] and sum(not c["skipped"] for c in summary["criteria"]) == 6


def test_the_plant_log_of_a_lockstep_run_is_strict_judges_as_the_controller_does_and_renders(tmp_path):
    from tests.test_log_schema import _assert_strict, validate

    require_private_netns()
    r = pair(tmp_path, ("paper_sec5_2", "--lockstep"), ("paper_sec5_2", "--lockstep"))
    assert r["code"] == 0, r["stdout"] + r["stderr"]
    checked = validate(r["log"])
    _assert_strict(checked, {TOPIC_PLANT_STEP: 3000, "/can/frames": 12000, "/hil/summary": 1})
    assert checked.counts[TOPIC_PLANT_STEP] == 3000
    log = read_log(r["log"])
    assert log.metadata["node"] == "plant" and log.attachments["config.toml"] == SEC52.read_bytes()
    results = log.summary["criteria"]
    assert len(results) == 6 and all(c["passed"] and not c["skipped"] for c in results)
    assert log.summary["criteria_counts"] == {"total": 6, "judged": 6, "passed": 6, "failed": 0, "not_judged": 0}
    full = "6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged"  # the plant's summary says as the controller's
    assert full in r["stdout"].splitlines() and full in r["control"].splitlines()
    st = log.summary["plant"]
    assert st["steps"] == st["fresh_steps"] == st["commands"] == st["statuses"] == 3000 and st["safe_steps"] == 0
    # The plant judges its own truth: the controller's figures come from the states it was sent
    # (quantised to the frame's scale), so both agree to that scale.
    control = {line.split()[1] + line.split()[3]: line for line in r["control"].splitlines() if "  PASS  " in line}
    assert len(control) == 6
    for c in results:
        if c["metric"] in ("max_abs_y", "rms_y", "max_abs_x2"):
            line = next(v for k, v in control.items() if k == c["metric"] + c["criterion"].split()[2])
            assert c["value"] == pytest.approx(float(line.split("measured ")[1].split(",")[0]), rel=2e-3, abs=2e-5)
    step = log.plant_steps[1500]
    assert step["x1_measured"] == pytest.approx(step["x1"], abs=0.5e-5 + 1e-12)  # the state frame's scale
    assert {"command_cycle", "command_ack", "command_age", "fault_estimate", "controller_mode"} <= set(step)
    out = tmp_path / "report"
    rep = subprocess.run([sys.executable, "-m", "hil", "report", str(r["log"]), "-o", str(out)], cwd=ROOT, env=ENV,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert rep.returncode == 0, rep.stderr
    html = (out / "report.html").read_text()
    assert "max_abs_y" in html and len(html) > 10_000
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics  # the report's figures, from the plant's steps


@pytest.mark.timing
def test_hil_plant_live_serves_its_steps_to_a_foxglove_client(tmp_path):
    from tests.test_live import client, free_port, require_node

    require_private_netns()
    node = require_node()
    port = free_port()
    log = tmp_path / "plant.mcap"
    plant = hil("plant", "paper_sec5_2", "--bus", "udp", "--duration", "5", "--log", str(log), "--allow-skip",
                "--live", f"127.0.0.1:{port}")  # fmt: skip
    watcher = client(node, port, tmp_path / "client.json")
    control = hil("control", "paper_sec5_2", "--bus", "udp", "--duration", "6", "--no-log")
    try:
        out, err = plant.communicate(timeout=60)
        watcher.communicate(timeout=30)
        control.communicate(timeout=30)
    finally:
        for p in (plant, watcher, control):
            p.kill()
    assert plant.returncode == 0, out + err
    got = json.loads((tmp_path / "client.json").read_text())
    assert not got["errors"] and TOPIC_PLANT_STEP in {c["topic"] for c in got["channels"]}
    live = {m["data"]["step"]: m["data"] for m in got["messages"].get(TOPIC_PLANT_STEP, [])}
    logged = {s["step"]: s for s in read_log(log).plant_steps}
    assert len(logged) == 500 and len(live.keys() & logged.keys()) >= 0.95 * len(logged)
    assert all(live[k] == logged[k] for k in live.keys() & logged.keys())
    assert got["counts"].get("/hil/summary") == 1
