"""Lockstep survives lost frames in both directions and stays bit-identical to the simulation."""

from __future__ import annotations

import threading

import can
import pytest

from hil.links.can.port import CanPort
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.sim.plant import PlantSimulator
from hil.sim.simulate import simulate

pytestmark = pytest.mark.timing  # every test here runs on the wall clock (pyproject.toml: markers)


def lossy(bus: can.BusABC, every: int) -> can.BusABC:
    """Drop every ``every``-th frame this bus sends, as a lossy multicast bus might."""
    send = bus.send
    count = [0]

    def maybe_send(msg, timeout=None):
        count[0] += 1
        if count[0] % every:
            send(msg, timeout)

    bus.send = maybe_send  # type: ignore[method-assign]
    return bus


def test_lockstep_with_lost_states_and_commands_recovers_and_is_bit_identical(sec52):
    n = 600
    ctrl_bus = lossy(can.Bus(interface="virtual", channel="lossy"), every=23)
    plant_bus = lossy(can.Bus(interface="virtual", channel="lossy"), every=17)
    try:
        plant = PlantSimulator(sec52.model, sec52.fault, sec52.x0, sec52.ts, sec52.substeps)
        plant_node = PlantNode(
            plant,
            CanPort(plant_bus, accepts=("actuator_command",)),
            PlantOptions(ts=sec52.ts, steps=n, lockstep=True, resend_interval=0.01, max_resends=50),
        )
        outcome: dict[str, object] = {}

        def plant_thread() -> None:
            try:
                outcome["stats"] = plant_node.run()
            except BaseException as exc:  # read below: the plant must end by itself, without one
                outcome["error"] = exc

        thread = threading.Thread(target=plant_thread, daemon=True)
        thread.start()
        records = []
        node = ControllerNode(
            sec52.build_controller(),
            CanPort(ctrl_bus, accepts=("plant_state", "fault_truth")),
            ControllerOptions(ts=sec52.ts, cycles=n, lockstep=True, peer_timeout=5.0),
            on_cycle=records.append,
        )
        node.run()
        thread.join(10)
        assert not thread.is_alive(), "the plant thread did not end within 10 s of the controller"
    finally:
        ctrl_bus.shutdown()
        plant_bus.shutdown()
    # the plant ran its n steps and returned its stats: no exception, no early return
    assert "error" not in outcome, repr(outcome.get("error"))
    assert outcome["stats"] is plant_node.stats and plant_node.stats.steps == n
    assert plant_node.stats.commands >= n and plant_node.stats.safe_steps == 0
    # each command applied once, in order, as the frame carries it (U: resolution 1e-4)
    assert list(plant_node.applied) == pytest.approx([r["u"] for r in records], abs=0.5e-4 + 1e-12)
    sim = simulate(sec52, codec=True)
    assert len(records) == n and all(r["stepped"] for r in records)
    assert [r["u"] for r in records] == list(sim["u"][:n])
    assert [r["x1"] for r in records] == list(sim["x1"][:n])
    assert plant_node.stats.resends >= 20  # losses really happened and were recovered
    assert node.stats.resent_commands >= 5
    # a lost state is re-sent with the same counter: the controller never differenced over a gap
    assert sum(r["restart"] for r in records) == 1
