"""``hil plant``: the plant emulator alone, the rig for a controller hil did not write (also
the child process of ``hil run``)."""

from __future__ import annotations

import argparse

from hil.cli.common import (
    add_allow_skip,
    add_bus_args,
    add_clock_arg,
    add_live_arg,
    add_rt_args,
    bus_scenario,
    bus_spec,
    finish_run,
    is_mavlink,
    live_session,
    logged,
    naming_file,
    open_log,
    start_live,
    with_plant_clock,
)
from hil.exitcodes import EPILOG


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plant",
        help="the plant emulator alone: the rig for an outside controller (ECU, firmware), judged on the plant's truth",
        description="Integrate the scenario's plant and fault and publish PlantState and FaultTruth every "
        "Ts on the bus, for a controller on the other end (an ECU on can0, firmware over slcan, hil "
        "control). Each interval is driven by the newest valid ActuatorCommand that arrived by its "
        "deadline (zero-order hold); without one for [hil] command_timeout (default 3 Ts) the safe "
        "command, flagged in the state frames. In real time the plant first holds x0 until the "
        "controller answers ([hil] plant_start = \"wait\", within start_timeout). At the end: the "
        "per-phase table and the scenario's criteria on the plant's true state (fault-estimate "
        "criteria from the controller's ControllerStatus frames), steps, late decisions, frames "
        "refused by reason; an MCAP log (frames in and out, one /hil/plant_step record per step, "
        "events, summary, scenario and DBC). A diverging plant ends the run with exit 1 and a "
        "complete log. See docs/ecu.md.",
        epilog=EPILOG + " A controller that never answers (plant_start = \"wait\") or a diverging "
        "plant: 1.",
    )
    add_bus_args(p, "auto")
    add_rt_args(p)
    p.add_argument(
        "--log", metavar="FILE.mcap", help="MCAP log of the plant's side (default runs/<time>-<config>-plant.mcap)"
    )
    p.add_argument("--no-log", action="store_true", help="do not write a log")
    add_allow_skip(p)
    add_clock_arg(p, "--clock-ppm")
    p.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    p.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)  # hil run's ready pipe
    p.add_argument("--go-fd", type=int, help=argparse.SUPPRESS)  # hil run's release (hil.nodes.plantproc)
    add_live_arg(p)
    p.set_defaults(func=command, log_split=None)


def command(args: argparse.Namespace) -> int:
    sc = with_plant_clock(bus_scenario(args), args.clock_ppm)
    spec = bus_spec(args)
    if args.parent_pid is not None:
        return _child(args, sc, spec)
    return _rig(args, sc, spec)


def _child(args: argparse.Namespace, sc, spec) -> int:
    """The plant of ``hil run``: the controller's side logs and judges; a line on stderr."""
    from hil.nodes.runner import run_plant_process

    server = start_live(args, is_mavlink(args))
    live = live_session(args, sc, None, server, node="plant") if server is not None else None
    hooks = live.wrap({}) if live is not None else None
    if live is not None:
        live.status = None
        live.start()
    try:
        with naming_file(sc):
            return run_plant_process(
                sc, spec, args.lockstep, args.duration, args.parent_pid, args.realtime, args.cpu,
                args.ready_fd, hooks=hooks, go_fd=args.go_fd,
            )  # fmt: skip
    finally:
        if live is not None:
            live.finish(None)


def _rig(args: argparse.Namespace, sc, spec) -> int:
    """``hil plant`` on its own: log, summary, criteria and exit code of the plant's side."""
    from hil.links.open import preflight
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig, summarize_plant
    from hil.nodes.runner import steps_for

    preflight(spec)  # a missing interface is one line, before a log is made for it
    server = start_live(args, is_mavlink(args), plant=True)
    rec = open_log(args, sc, "plant", bus=spec.describe(), lockstep=str(args.lockstep), node="plant")
    live = live_session(args, sc, rec, server, node="plant")
    outcome = logged(
        rec,
        sc,
        lambda hooks: run_plant_rig(sc, spec, args.lockstep, steps_for(sc, args.duration), args.realtime, args.cpu, hooks),
        live=live,
        plant=True,
    )
    return finish_run(sc, outcome, rec, args.allow_skip, spec, live, judge=(evaluate_plant, summarize_plant))
