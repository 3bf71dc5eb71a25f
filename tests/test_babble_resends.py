"""Re-sends are not babbling (issue 17, item 3): a lockstep run whose frames are lost or
late makes both nodes re-send byte-identical frames, and none of them is a babbling frame;
a flood of random frames on an id, or a replayed copy far beyond the re-send rules, is."""

from __future__ import annotations

import random
import threading
import time

import can
import pytest

from hil.links.can.codec import Encoder
from hil.links.can.port import CanPort
from hil.links.checks.babble import BabbleMonitor, BabbleSettings
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.sim.plant import PlantSimulator
from hil.values import ActuatorCommand
from tests.test_lockstep_loss import lossy


def stalling(bus: can.BusABC, every: int, stall: float) -> can.BusABC:
    """Hold every ``every``-th frame this bus sends for ``stall`` s before it goes out (a
    full transmit queue, a busy CPU, a slow USB adapter): the peer's re-sends pile up."""
    send = bus.send
    count = [0]

    def slow_send(msg, timeout=None):
        count[0] += 1
        if count[0] % every == 0:
            time.sleep(stall)
        send(msg, timeout)

    bus.send = slow_send  # type: ignore[method-assign]
    return bus


def _lockstep(sec52, n: int, ctrl_bus: can.BusABC, plant_bus: can.BusABC, **plant_opts):
    events: list[dict] = []
    try:
        plant = PlantSimulator(sec52.model, sec52.fault, sec52.x0, sec52.ts, sec52.substeps)
        plant_port = CanPort(plant_bus, accepts=("actuator_command",), on_event=events.append)
        plant_node = PlantNode(plant, plant_port, PlantOptions(ts=sec52.ts, steps=n, lockstep=True, **plant_opts))
        thread = threading.Thread(target=plant_node.run, daemon=True)
        thread.start()
        ctrl_port = CanPort(ctrl_bus, accepts=("plant_state", "fault_truth"), on_event=events.append)
        node = ControllerNode(
            sec52.build_controller(),
            ctrl_port,
            ControllerOptions(ts=sec52.ts, cycles=n, lockstep=True, peer_timeout=5.0),
        )
        node.run()
        thread.join(10)
    finally:
        ctrl_bus.shutdown()
        plant_bus.shutdown()
    return plant_node, node, events


@pytest.mark.timing
def test_lockstep_with_late_and_lost_frames_has_no_babbling_onset(sec52):
    """The controller's every 41st frame goes out 0.3 s late (30 re-send intervals: the plant
    re-sends its state 30 times and the controller answers each with its last command, a
    burst of byte-identical copies at the plant), and both directions lose frames."""
    n = 400
    ctrl_bus = stalling(lossy(can.Bus(interface="virtual", channel="resends"), every=23), every=41, stall=0.3)
    plant_bus = lossy(can.Bus(interface="virtual", channel="resends"), every=17)
    plant, ctrl, events = _lockstep(sec52, n, ctrl_bus, plant_bus, resend_interval=0.01, max_resends=50)
    assert ctrl.stats.cycles == n
    assert plant.stats.resends >= 100  # the stalls and losses really made both re-send
    assert ctrl.stats.resent_commands >= 100
    assert plant.port.stats["unexpected"] + plant.port.stats["stale"] >= 100  # copies reached the plant
    assert plant.port.babbling == {"actuator_command": 0}
    assert ctrl.port.babbling == {"plant_state": 0, "fault_truth": 0}
    assert not [e for e in events if e["kind"] == "babbling"]


def test_a_flood_of_random_frames_on_the_command_id_during_lockstep_is_still_babbling(sec52):
    """cangen-like: random frames on 0x121 at about 2 kHz while the plant runs in lockstep."""
    n = 150
    ctrl_bus = can.Bus(interface="virtual", channel="flooded")
    plant_bus = can.Bus(interface="virtual", channel="flooded")
    flood_bus = can.Bus(interface="virtual", channel="flooded")
    stop = threading.Event()
    rng = random.Random(3)

    def flood() -> None:
        while not stop.is_set():
            for _ in range(20):
                flood_bus.send(can.Message(arbitration_id=0x121, is_extended_id=False, data=rng.randbytes(8)))
            time.sleep(0.01)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        plant, ctrl, events = _lockstep(sec52, n, ctrl_bus, plant_bus)
    finally:
        stop.set()
        thread.join(5)
        flood_bus.shutdown()
    assert ctrl.stats.cycles == n
    assert plant.port.babbling["actuator_command"] >= 1
    assert any("0x121 (actuator_command)" in e["message"] for e in events if e["kind"] == "babbling")


def _command_frames(n: int):
    enc = Encoder()
    return [enc.encode(ActuatorCommand(0.1 * k, k & 0xF, k)) for k in range(n)]


def test_copies_within_the_resend_budget_are_not_counted_and_beyond_it_are():
    s = BabbleSettings(window=10, factor=2.0)
    frames = _command_frames(40)
    # Each accepted frame followed by as many copies as lockstep may send (max_resends + 1).
    m = BabbleMonitor(s)
    t = 0.0
    for f in frames:
        t += 0.01
        assert m.frame(t, True, f.data) is None
        for _ in range(s.repeats):
            t += 1e-4
            assert m.frame(t, False, f.data) is None
    assert m.onsets == 0
    # A replayer repeating one accepted frame far beyond the budget: babbling.
    m = BabbleMonitor(s)
    m.frame(0.0, True, frames[0].data)
    verdicts = [m.frame(1e-4 * i, False, frames[0].data) for i in range(1, s.repeats + 30)]
    assert "start" in verdicts and m.onsets == 1
    # A copy of a frame never accepted (a replay of an old one) is no re-send.
    m = BabbleMonitor(s)
    m.frame(0.0, True, frames[5].data)
    verdicts = [m.frame(1e-4 * i, False, frames[1].data) for i in range(1, 25)]
    assert "start" in verdicts


def test_the_copy_budget_follows_the_lockstep_resend_rules():
    """The plant re-sends a state at most max_resends times and the controller answers each
    repeat once (plus the first frame's copy): that many copies of one frame are re-sends."""
    assert BabbleSettings().repeats == PlantOptions.max_resends + 1
