"""The plant tells its log when it waits (``PlantNode.on_busy``), as the controller does: in
lockstep once a step, while the controller computes its answer (an inline log writes the last
step then); in real time until each deadline (a writer thread works only then, ``hil.idle``)."""

from __future__ import annotations

import itertools
import threading

import can
import pytest

from hil.links.can.port import CanPort
from hil.log.reader import read_log
from hil.log.recorder import Recorder
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.sim.plant import PlantSimulator


def plant_of(sc) -> PlantSimulator:
    return PlantSimulator(sc.model, sc.fault, sc.x0, sc.ts, sc.substeps)


def test_a_lockstep_plant_waits_once_a_step_and_its_inline_log_holds_every_step_and_frame(sec52, tmp_path):
    n = 200
    ctrl_bus = can.Bus(interface="virtual", channel="idle-lockstep", receive_own_messages=False)
    plant_bus = can.Bus(interface="virtual", channel="idle-lockstep", receive_own_messages=False)
    rec = Recorder(tmp_path / "plant.mcap", time_base="run", inline=True)
    calls: list[tuple[bool, float | None, int, int]] = []

    def on_busy(busy: bool, until: float | None = None) -> None:
        calls.append((busy, until, node.stats.steps, rec.counts["/can/frames"]))
        rec.loop_busy(busy, until)

    try:
        node = PlantNode(plant_of(sec52), CanPort(plant_bus, accepts=("actuator_command", "controller_status"),
                                                  on_frame=rec.frame),
                         PlantOptions(ts=sec52.ts, steps=n, lockstep=True), on_step=rec.plant_step,
                         on_busy=on_busy)  # fmt: skip
        thread = threading.Thread(target=node.run, daemon=True)
        thread.start()
        ControllerNode(
            sec52.build_controller(),
            CanPort(ctrl_bus, accepts=("plant_state", "fault_truth")),
            ControllerOptions(ts=sec52.ts, cycles=n, lockstep=True, peer_timeout=5.0),
        ).run()
        thread.join(10)
        assert not thread.is_alive()
    finally:
        ctrl_bus.shutdown()
        plant_bus.shutdown()
    rec.close({})
    waits = [c for c in calls if not c[0]]
    assert len(waits) == n and [c[0] for c in calls] == [False, True] * n  # idle, then busy, each step
    assert all(until is None for _, until, _, _ in waits)  # lockstep: until the answer comes
    assert [steps for _, _, steps, _ in waits] == list(range(n))  # before step k is integrated
    # written in the waits: by step k's wait the frames of the steps before it are in the file
    assert all(written >= 3 * k for _, _, k, written in waits[1:])
    log = read_log(tmp_path / "plant.mcap")
    assert len(log.plant_steps) == n and log.summary["log_dropped"] == 0
    assert sum(f["direction"] == "tx" for f in log.frames) == 2 * n + 1  # FaultTruth, PlantState; the first twice


def test_a_real_time_plant_is_idle_until_each_deadline_on_the_hosts_clock(sec52):
    n = 30
    bus = can.Bus(interface="virtual", channel="idle-realtime", receive_own_messages=False)
    calls: list[tuple[bool, float | None]] = []
    try:
        opts = PlantOptions(ts=sec52.ts, steps=n, plant_start="immediate")
        node = PlantNode(plant_of(sec52), CanPort(bus, accepts=("actuator_command",)), opts,
                         on_busy=lambda busy, until=None: calls.append((busy, until)))  # fmt: skip
        stats = node.run()
    finally:
        bus.shutdown()
    assert stats.steps == n and stats.safe_steps == n  # nobody answers: the safe command each step
    assert [busy for busy, _ in calls] == [False, True] * n
    untils = [until for busy, until in calls if not busy]
    # each wait ends at the next deadline, t0 + j * period: one period apart to rounding
    assert [b - a for a, b in itertools.pairwise(untils)] == pytest.approx([opts.period] * (n - 1), abs=1e-9)
