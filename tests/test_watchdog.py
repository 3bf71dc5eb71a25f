"""Watchdogs: the controller goes SAFE on stale states and recovers; the plant applies its
safe command when commands stop."""

from __future__ import annotations

import contextlib
import math

import pytest

from hil.diagnose.replay import replay
from hil.links.base import Received
from hil.nodes.controller import ControllerNode, PeerLost
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.sim.plant import PlantSimulator
from hil.values import ActuatorCommand, PlantState
from tests.fakes import FakeClock, ScriptedPlantPort

TS = 0.01


def trajectory(k: int) -> tuple[float, float]:
    t = k * TS
    return 0.5 * math.exp(-t), -0.5 * math.exp(-t)


def run_node(sec52, script, cycles=200, **opts):
    clock = FakeClock()
    port = ScriptedPlantPort(clock, TS, script)
    records = []
    node = ControllerNode(
        sec52.build_controller(),
        port,
        ControllerOptions(ts=TS, cycles=cycles, **opts),
        clock=clock,
        on_cycle=records.append,
    )
    node.run()
    return node, port, records


def test_controller_sends_safe_command_within_3_cycles_of_states_stopping_and_freezes_adaptation(sec52):
    gap = range(100, 140)
    _node, port, records = run_node(sec52, lambda k: None if k in gap else trajectory(k))
    first_safe = next(r["cycle"] for r in records if r["mode"] == "SAFE")
    assert 100 < first_safe <= 103
    cmds = {r["cycle"]: r for r in records}
    assert all(cmds[c]["u"] == 0.0 for c in range(first_safe, 140))
    safe_cmds = [v for t, v in port.commands() if v.safe]
    assert len(safe_cmds) >= 37 and all(v.u == 0.0 for v in safe_cmds)
    assert any(v.mode == "SAFE" for _, v in port.statuses())
    # adaptation frozen: no learning while SAFE
    assert not any(r["adapt"] for r in records if r["mode"] == "SAFE")


def test_weights_and_integrator_do_not_change_while_safe(sec52):
    snapshots = {}
    clock = FakeClock()
    port = ScriptedPlantPort(clock, TS, lambda k: None if 100 <= k < 140 else trajectory(k))
    ctrl = sec52.build_controller()

    def spy(rec):
        snapshots[rec["cycle"]] = (rec["mode"], ctrl.state.weights, ctrl.state.u2)

    ControllerNode(ctrl, port, ControllerOptions(ts=TS, cycles=150), clock=clock, on_cycle=spy).run()
    safe = [c for c, (m, _, _) in snapshots.items() if m == "SAFE"]
    assert len(safe) >= 40
    w0, u20 = snapshots[safe[0]][1:]
    assert all(snapshots[c][1] == w0 and snapshots[c][2] == u20 for c in safe)


def test_states_resuming_bring_run_back_after_recover_cycles_without_derivative_kick(sec52):
    node, _port, records = run_node(
        sec52, lambda k: None if 100 <= k < 140 else trajectory(k), recover_cycles=5
    )
    back = next(r["cycle"] for r in records if r["cycle"] > 140 and r["mode"] == "RUN")
    assert back == 144  # states 140..144 fresh: the 5th fresh cycle is RUN again
    by = {r["cycle"]: r for r in records}
    assert by[140]["restart"] and not by[140]["adapt"] and by[140]["u"] == 0.0
    # no kick: the first RUN cycle differences consecutive samples, s and u continue smoothly
    assert not by[back]["restart"] and by[back]["adapt"]
    assert abs(by[back]["s"] - by[back - 1]["s"]) <= 0.05 * abs(by[back - 1]["s"]) + 0.01
    assert abs(by[back]["u"] - by[99]["u"]) <= 0.1 * abs(by[99]["u"])
    assert node.stats.mode_changes >= 3


def test_a_lost_state_is_differenced_over_2_periods_not_restarted_and_replays_bit_exact(sec52):
    node, _port, records = run_node(sec52, lambda k: None if k == 50 else trajectory(k), cycles=80)
    by = {r["cycle"]: r for r in records}
    assert not by[50]["stepped"] and by[50]["periods"] is None  # no fresh state: the held command
    assert by[51]["periods"] == 2 and not by[51]["restart"] and by[51]["mode"] == "RUN"
    assert [r["cycle"] for r in records if r["restart"]] == [0]  # only the first state
    assert [r["cycle"] for r in records if r["stepped"] and r["periods"] != 1] == [51]
    assert node.stats.safe_cycles == 0
    # The firmware's differences spanned 2 Ts: s and the fault estimate as by hand.
    (x1a, x2a), (x1b, x2b) = trajectory(49), trajectory(51)
    c = sec52.controller_tables["anneftcs"]
    dx1, dx2 = (x1b - x1a) / (2 * TS), (x2b - x2a) / (2 * TS)
    assert by[51]["fault_estimate"] == pytest.approx(dx1 - 0.5 * (x2a + x2b), rel=1e-12)
    assert by[51]["s"] == pytest.approx(c["c1"] * dx1 + dx2 + by[51]["fhat"] + c["c2"] * x1b, rel=1e-12)
    # no kick: s continues as if nothing was lost
    assert abs(by[51]["s"] - by[49]["s"]) <= 0.1 * abs(by[49]["s"]) + 0.01
    result = replay(sec52, records)
    assert result.ok and result.identical == result.cycles == 80


def test_a_gap_beyond_the_e2e_window_or_after_safe_restarts_the_history(sec52):
    lost = {30, 31, 32, 33}  # delta 5 > max_periods 3
    _node, _port, records = run_node(sec52, lambda k: None if k in lost else trajectory(k), cycles=60)
    by = {r["cycle"]: r for r in records}
    assert by[34]["restart"] and by[34]["periods"] == 1
    _node, _port, records = run_node(
        sec52, lambda k: None if k in {30, 31} else trajectory(k), cycles=60, max_state_age=0.015
    )
    by = {r["cycle"]: r for r in records}
    assert by[31]["mode"] == "SAFE" and by[32]["restart"]  # a gap of 3, but SAFE came between
    _node, _port, records = run_node(
        sec52, lambda k: None if k in {30, 31} else trajectory(k), cycles=60, max_periods=2
    )
    assert {r["cycle"] for r in records if r["restart"]} == {0, 32}


def test_lockstep_controller_gives_up_with_clear_error_when_plant_is_lost(sec52):
    with pytest.raises(PeerLost, match=r"no PlantState received for 0\.5 s"):
        run_node(sec52, lambda k: trajectory(k) if k < 10 else None, lockstep=True, peer_timeout=0.5)


class CommandPort:
    """Plant-side fake: commands answer each state until ``stop_after`` states."""

    def __init__(self, clock: FakeClock, stop_after: int):
        self.clock = clock
        self.stop_after = stop_after
        self.states: list[tuple[float, PlantState]] = []
        self._pending: list[Received] = []
        self._alive = 0

    def send(self, value):
        from hil.links.can.codec import Encoder

        frame = Encoder().encode(value)
        if isinstance(value, PlantState):
            self.states.append((self.clock.t, value))
            if len(self.states) <= self.stop_after:
                cmd = ActuatorCommand(1.5, frame.alive, len(self.states))
                self._pending.append(Received("actuator_command", cmd, self._alive, 0, self.clock.t + 0.002))
                self._alive = (self._alive + 1) & 0xF
        return frame

    def resend(self, frame):
        """Re-sends reach no one on this scripted bus."""

    def expect(self, kind, check):
        """This scripted bus carries only the answers the test scripts."""

    def receive(self, timeout):
        due = [r for r in self._pending if r.time <= self.clock.t + timeout]
        if due:
            r = due[0]
            self._pending.remove(r)
            self.clock.t = max(self.clock.t, r.time)
            return r
        self.clock.t += timeout
        return None

    def batch(self):
        return contextlib.nullcontext()

    def close(self):
        """Nothing to release."""

    down_reason = ""

    def down_for(self):
        return 0.0


def test_plant_applies_safe_command_and_flags_it_when_commands_stop(sec52):
    clock = FakeClock()
    port = CommandPort(clock, stop_after=50)
    plant = PlantSimulator(sec52.model, sec52.fault, sec52.x0, TS)
    node = PlantNode(plant, port, PlantOptions(ts=TS, steps=100), clock=clock)
    node.run()
    applied = list(node.applied)
    assert applied[:50] == [1.5] * 50
    # the last command is held for at most command_timeout = 3 Ts, then the safe command
    assert all(u == 1.5 for u in applied[50:52])
    assert all(u == 0.0 for u in applied[53:])
    assert node.stats.safe_steps >= 47
    flagged = [s.safe for _, s in port.states]
    assert not any(flagged[:51]) and all(flagged[54:])


def test_plant_lockstep_gives_up_after_bounded_resends(sec52):
    clock = FakeClock()
    port = CommandPort(clock, stop_after=3)
    plant = PlantSimulator(sec52.model, sec52.fault, sec52.x0, TS)
    opts = PlantOptions(ts=TS, steps=10, lockstep=True, resend_interval=0.01, max_resends=5)
    with pytest.raises(PeerLost, match="no command answering state 3"):
        PlantNode(plant, port, opts, clock=clock).run()
    assert plant.k == 3


def test_bus_error_mid_run_ends_with_one_line_error_after_trying_the_safe_command(sec52):
    from hil.links.can.bus import BusError

    class FailingPort(ScriptedPlantPort):
        def send(self, value):
            if len(self.sent) >= 41:  # the first command goes out twice (its copy confirms it)
                self.sent.append((self.clock.t, "FAILED " + type(value).__name__))
                raise BusError("bus error while sending 0x121: Transmit buffer full")
            return super().send(value)

    clock = FakeClock()
    port = FailingPort(clock, TS, trajectory)
    node = ControllerNode(sec52.build_controller(), port, ControllerOptions(ts=TS, cycles=100), clock=clock)
    with pytest.raises(BusError, match="Transmit buffer full") as exc:
        node.run()
    assert "\n" not in str(exc.value)
    assert node.mode == "STOPPED"
    # the failing cycle, then the shutdown's attempt at the safe command
    assert [v for _, v in port.sent[41:]] == ["FAILED ActuatorCommand", "FAILED ActuatorCommand"]


def test_realtime_request_refused_gives_warnings_not_errors(monkeypatch):
    import os

    from hil.nodes.clock import enable_realtime

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    warnings = enable_realtime(cpu=0, lock_memory=False)
    assert any("SCHED_FIFO" in w and "not permitted" in w for w in warnings)
    assert any("cannot pin to CPU 0" in w for w in warnings)


def test_monotonic_clock_wakes_at_or_after_the_deadline():
    import time

    from hil.nodes.clock import MonotonicClock

    clock = MonotonicClock(spin=0.0005)
    for _ in range(20):
        deadline = time.monotonic() + 0.002
        assert clock.sleep_until(deadline) >= deadline


class _DuplicateFaultTruthPort(ScriptedPlantPort):
    """Delivers a re-sent copy (``duplicate``, no value) of every FaultTruth it delivers, as a
    port does for a byte-identical repeat on the bus (another sender on the same id)."""

    def _produce(self) -> None:
        before = len(self._pending)
        super()._produce()
        for r in [r for r in self._pending[before:] if r.kind == "fault_truth"]:
            self._pending.append(Received("fault_truth", None, r.alive, 0, r.time, duplicate=True))


def test_a_duplicate_fault_truth_is_ignored_not_a_crash(sec52):
    clock = FakeClock()
    port = _DuplicateFaultTruthPort(clock, TS, trajectory)
    truths = []
    node = ControllerNode(
        sec52.build_controller(), port, ControllerOptions(ts=TS, cycles=100), clock=clock,
        on_fault_truth=truths.append,
    )  # fmt: skip
    stats = node.run()
    assert stats.cycles == 100 and stats.safe_cycles == 0
    assert [t["step"] for t in truths] == list(range(len(truths))) and len(truths) >= 99  # each once
