"""The offline closed loop: plant simulator and firmware controller, no bus.

With ``codec="can"`` (or True) states and commands pass through the CAN frame encoder and
decoder on their way, exactly as on the bus, with ``codec="mavlink"`` through the MAVLink
codec (float32, the roll quaternion, ``u_scale``), so that a HIL run can be compared to the
bit with a simulation that leaves out only the transport.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_model import ModelError
from hil.errors import UserError
from hil.scenario.config import Scenario
from hil.sim.plant import PlantModelError, PlantSimulator
from hil.sim.realism import RealisticPlant
from hil.trace import REALISM_COLUMNS, Trace, cycle_record

Hook = Callable[[dict[str, Any]], None]


def build_plant(scenario: Scenario) -> RealisticPlant:
    """The plant of a scenario, realism included: the one place ``hil sim`` and the emulator get it."""
    r = scenario.realism
    sim = PlantSimulator(
        r.true_model(scenario.model), scenario.fault, scenario.x0, scenario.ts, scenario.substeps
    )
    return RealisticPlant(sim, r)


def _codec_channels(
    scenario: Scenario, clock: Callable[[], float], on_frame: Hook | None
) -> tuple[Callable[[float, float], tuple[float, float]], Callable[[float], float]]:
    from hil.links.can.codec import Decoder, Encoder
    from hil.values import ActuatorCommand, PlantState

    # The scenario's frame layout (E2E profile or user DBC): the same quantisation as on the bus.
    layout, ids = scenario.hil.layout, scenario.hil.frame_ids()
    enc, dec = Encoder(ids, layout), Decoder(ids, layout)

    def through(value):
        frame = enc.encode(value)
        assert frame is not None  # every layout carries states and commands
        if on_frame is not None:
            on_frame(
                {
                    "t": clock(),  # the run time; the recorder adds the wall clock
                    "id": frame.arbitration_id,
                    "dlc": len(frame.data),
                    "data": frame.data.hex(),
                    "direction": "tx",
                    "kind": frame.kind,
                    "reject": None,
                }
            )
        result = dec.decode(frame.arbitration_id, frame.data, frame.extended)
        if not result.ok:  # only a non-finite value can be refused here, and the plant catches those
            raise RuntimeError(f"codec refused {value}: {result.reject}")
        return result.value

    def state_channel(x1: float, x2: float) -> tuple[float, float]:
        value = through(PlantState(x1, x2))
        return value.x1, value.x2

    def command_channel(u: float) -> float:
        return through(ActuatorCommand(u, 0, 0)).u

    return state_channel, command_channel


def _mavlink_channels(
    scenario: Scenario, clock: Callable[[], float], on_frame: Hook | None
) -> tuple[Callable[[float, float], tuple[float, float]], Callable[[float], float]]:
    from hil.links.mavlink.codec import MavlinkCodec, MavlinkSettings
    from hil.values import ActuatorCommand, PlantState

    settings = scenario.mavlink if scenario.mavlink is not None else MavlinkSettings()
    # The two ends' codecs, as on the link: the vehicle's packets decoded by the controller's.
    ends = {role: MavlinkCodec(settings, role, scenario.ts) for role in ("plant", "controller")}

    def through(value, sender: str, receiver: str):
        (kind, raw), *_ = ends[sender].encode(value)
        (d,) = ends[receiver].feed(raw, datagram=True)
        if on_frame is not None:
            on_frame(
                {
                    "t": clock(), "msgid": d.msgid, "name": d.name, "sysid": d.sysid,
                    "compid": d.compid, "data": raw.hex(), "direction": "tx", "kind": kind, "reject": None,
                }
            )  # fmt: skip
        if d.reject is not None:  # only a non-finite value can be refused here, and the plant catches those
            raise RuntimeError(f"codec refused {value}: {d.reject}")
        return d.value

    def state_channel(x1: float, x2: float) -> tuple[float, float]:
        value = through(PlantState(x1, x2), "plant", "controller")
        return value.x1, value.x2

    def command_channel(u: float) -> float:
        return through(ActuatorCommand(u, 0, 0), "controller", "plant").u

    return state_channel, command_channel


CODECS = {"can": _codec_channels, "mavlink": _mavlink_channels}


def simulate(
    scenario: Scenario,
    controller: str | None = None,
    codec: bool | str = False,
    progress: Callable[[int, int], None] | None = None,
    on_cycle: Hook | None = None,
    on_frame: Hook | None = None,
) -> Trace:
    """Run the scenario's closed loop for its duration; one trace row per sample.

    ``on_cycle`` receives cycle records in the layout of the HIL loop's (so logs of
    simulations replay and report alike); ``on_frame`` the frames of the codec, if any.

    With ``[plant.realism]`` the columns x1, x2 are the measurement the controller got (as
    in a HIL run's trace) and the trace has ``REALISM_COLUMNS`` too: the true state (what
    the criteria judge) and the command the actuator applied. Without it the trace is as
    it always was, bit for bit.
    """
    name = controller or scenario.controller
    ctrl = scenario.build_controller(name)
    plant = build_plant(scenario)  # the emulator's plant too (hil.nodes.runner.plant_node)
    realistic = scenario.realism.active
    if codec is True:
        codec = "can"
    state_channel, command_channel = (
        CODECS[codec](scenario, lambda: plant.t, on_frame) if codec else (None, None)
    )
    n = scenario.n_samples
    rows = []
    truth: list[tuple[float, float, float]] = []  # x1_true, x2_true, u_applied per sample
    for k in range(n):
        x1, x2 = plant.measured()
        if state_channel is not None:
            x1, x2 = state_channel(x1, x2)
        try:
            u = ctrl.step(x1, x2)
        except ModelError as exc:
            where = f"{scenario.path}: [plant]: controller '{name}' at t = {plant.t:.2f} s"
            raise UserError(f"{where}: {exc}") from exc
        d = ctrl.diagnostics
        t, f = plant.t, plant.fault_now()
        rows.append((t, f, x1, x2, u, d.s, d.fhat, d.fault_estimate, d.u1, d.u2))
        if on_cycle is not None:
            on_cycle(
                cycle_record(
                    cycle=k, t=t, plant_step=k, deadline=t, wake=t, compute=0.0, state_age=0.0,
                    x1=x1, x2=x2, f=f, u=u, diagnostics=d, mode="RUN", stepped=True, adapt=True,
                    restart=k == 0, periods=1,
                )
            )  # fmt: skip
        x1_true, x2_true = plant.x1, plant.x2
        try:
            plant.advance(command_channel(u) if command_channel is not None else u)
        except PlantModelError as exc:
            raise PlantModelError(f"{scenario.path}: [plant]: {exc}") from exc
        if realistic:
            truth.append((x1_true, x2_true, plant.u_applied))
        if progress is not None and (k + 1) % 500 == 0:
            progress(k + 1, n)
    label = f"{name} ({scenario.path.stem}{f', {codec} codec' if codec else ''})"
    meta: dict[str, object] = {"controller": name, "scenario": str(scenario.path)}
    trace = Trace.from_rows(label, rows, meta)
    if not realistic:
        return trace
    meta["realism"] = scenario.realism.describe()
    extra = np.asarray(truth, dtype=float).reshape(-1, len(REALISM_COLUMNS))
    columns = {c: extra[:, i].copy() for i, c in enumerate(REALISM_COLUMNS)}
    return Trace(f"{label[:-1]}, {scenario.realism.describe()})", {**trace.data, **columns}, meta)
