"""``hil plant``: the plant emulator alone (also the child process of ``hil run``)."""

from __future__ import annotations

import argparse

from hil.cli.common import (
    add_bus_args,
    add_clock_arg,
    add_live_arg,
    add_rt_args,
    bus_scenario,
    bus_spec,
    is_mavlink,
    live_session,
    naming_file,
    start_live,
    with_plant_clock,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plant",
        help="the plant emulator alone, publishing PlantState and FaultTruth every Ts",
        description="Integrate the scenario's plant and fault, publish state every Ts, apply the newest "
        "valid ActuatorCommand (zero-order hold); without a valid command for [hil] command_timeout "
        "(default 3 Ts) apply the safe command and flag it.",
    )
    add_bus_args(p, "auto")
    add_rt_args(p)
    add_clock_arg(p, "--clock-ppm")
    p.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    p.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)  # hil run's ready pipe
    p.add_argument("--go-fd", type=int, help=argparse.SUPPRESS)  # hil run's release (hil.nodes.plantproc)
    add_live_arg(p)
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.nodes.runner import run_plant_process

    sc = with_plant_clock(bus_scenario(args), args.clock_ppm)
    spec = bus_spec(args)
    # The plant publishes its frames, events and health (no cycles, no log of its own); no
    # status line: its terminal is the controller's when hil run starts it.
    server = start_live(args, is_mavlink(args))
    live = live_session(args, sc, None, server, node="plant") if server is not None else None
    hooks = live.wrap({}) if live is not None else None
    if live is not None:
        live.status = None
        live.start()
    try:
        with naming_file(sc):
            return run_plant_process(
                sc,
                spec,
                args.lockstep,
                args.duration,
                args.parent_pid,
                args.realtime,
                args.cpu,
                args.ready_fd,
                hooks=hooks,
                go_fd=args.go_fd,
            )
    finally:
        if live is not None:
            live.finish(None)
