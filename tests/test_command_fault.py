"""No absurd command ever leaves: a failing firmware model or an out-of-limit u is a command
fault (SAFE, event, the step undone); the supervisor is pure and drives the same modes."""

from __future__ import annotations

import math
from dataclasses import replace

from firmware_model import NominalModel, make_controller
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions
from hil.nodes.supervisor import Supervisor, SupervisorSettings
from tests.fakes import FakeClock, ScriptedPlantPort

TS = 0.01


def trajectory(k: int) -> tuple[float, float]:
    return 0.5 * math.exp(-k * TS), -0.5 * math.exp(-k * TS)


def run(ctrl, cycles=100, **opts):
    clock = FakeClock()
    port = ScriptedPlantPort(clock, TS, trajectory)
    records, events = [], []
    node = ControllerNode(
        ctrl, port, ControllerOptions(ts=TS, cycles=cycles, **opts), clock=clock,
        on_cycle=records.append, on_event=events.append,
    )  # fmt: skip
    node.run()
    return node, port, records, events


def test_a_u_outside_the_command_limits_is_never_sent_and_puts_the_controller_in_safe(sec52):
    node, port, records, events = run(sec52.build_controller(), command_limits=(-1.0, 1.0))
    sent = [v.u for _, v in port.commands()]
    assert len(sent) == 101 and all(-1.0 <= u <= 1.0 for u in sent)  # 100 cycles + the stop
    assert all(r["mode"] == "SAFE" for r in records)  # the very first computed u is out of range
    faults = [e for e in events if e["kind"] == "command_fault"]
    assert len(faults) == node.stats.command_faults == 100
    assert "is outside [-1, 1]" in faults[0]["message"]
    assert all(r["command_fault"] for r in records)
    assert records[0]["adapt"] and not any(r["adapt"] for r in records[1:])  # SAFE: frozen


def test_a_faulty_step_is_undone_so_nothing_is_learnt_from_it(sec52):
    ctrl = sec52.build_controller()
    before = ctrl.state
    run(ctrl, cycles=20, command_limits=(-1.0, 1.0))
    assert ctrl.state == before  # every step faulted: the firmware state is the initial one


def test_a_model_that_fails_is_a_command_fault_not_a_crash(sec52):
    base = sec52.model
    # Q vanishes below x1 = 0.3 (reached after ~51 samples of the scripted trajectory).
    broken = NominalModel("broken", base.G, lambda x1, x2: base.Q(x1, x2) if x1 > 0.3 else 0.0)
    ctrl = make_controller("anneftcs", sec52.controller_tables["anneftcs"], TS, broken)
    _node, port, records, events = run(ctrl, cycles=80)
    first = next(r["cycle"] for r in records if r["command_fault"])
    assert 45 <= first <= 55
    assert all(r["mode"] == "RUN" for r in records[:first])
    assert all(r["mode"] == "SAFE" and r["u"] == 0.0 for r in records[first:])
    fault = next(e for e in events if e["kind"] == "command_fault")
    assert "the firmware model failed" in fault["message"]
    assert all(math.isfinite(v.u) for _, v in port.commands())


def test_the_supervisor_alone_gives_the_modes_of_the_watchdog_rules():
    sup = Supervisor(SupervisorSettings(max_state_age=0.03, recover_cycles=3))
    assert sup.cycle(False, None) is None and sup.mode == "INIT"
    assert sup.cycle(True, 0.002) == "INIT -> RUN: first plant state"
    assert sup.cycle(False, 0.025) is None and sup.mode == "RUN"
    assert sup.cycle(False, 0.035) == "RUN -> SAFE: watchdog: newest state is 0.0350 s old"
    assert [sup.cycle(True, 0.002) for _ in range(3)] == [None, None, "SAFE -> RUN: 3 fresh cycles"]
    assert sup.command_fault("command fault: u = nan") == "RUN -> SAFE: command fault: u = nan"
    assert sup.command_fault("again") is None  # already SAFE; recovery starts over
    assert sup.stop() == "SAFE -> STOPPED: run ended"


def test_lockstep_watchdog_ignores_wall_clock_age(sec52):
    # The states are 0.5 s old by the clock (> 3 Ts) when they arrive, but in lockstep the
    # cycle answers the newest state: logical age 0, never SAFE.
    clock = FakeClock()

    class LatePort(ScriptedPlantPort):
        def receive(self, timeout):
            r = super().receive(timeout)
            return None if r is None else replace(r, time=r.time - 0.5)

    node = ControllerNode(
        sec52.build_controller(), LatePort(clock, TS, trajectory),
        ControllerOptions(ts=TS, cycles=50, lockstep=True), clock=clock,
    )  # fmt: skip
    node.run()
    assert node.stats.safe_cycles == 0 and node.stats.stepped == 50
