"""``hil control``: the controller node alone, attached to a bus."""

from __future__ import annotations

import argparse

from hil.cli.common import (
    add_allow_skip,
    add_bus_args,
    add_live_arg,
    add_log_args,
    add_rt_args,
    bus_scenario,
    bus_spec,
    finish_run,
    is_mavlink,
    live_session,
    logged,
    open_log,
    start_live,
)
from hil.exitcodes import EPILOG


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "control",
        help="the controller node alone, attached to a bus (vcan0, can0, ...)",
        description="Read PlantState, run the firmware controller, send ActuatorCommand and "
        "ControllerStatus every Ts. Without --duration it runs until SIGINT/SIGTERM, then sends the "
        "safe command. A stale state (older than [hil] max_state_age, default 3 Ts) puts it in SAFE.",
        epilog=EPILOG,
    )
    add_bus_args(p, "auto")
    add_rt_args(p)
    add_log_args(p)
    add_allow_skip(p)
    add_live_arg(p)
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    import threading

    from hil.links.open import open_link
    from hil.nodes.runner import control, install_stop_signals, steps_for

    sc = bus_scenario(args)
    duration = args.duration
    spec = bus_spec(args)
    stop = threading.Event()
    install_stop_signals(stop)
    server = start_live(args, is_mavlink(args))
    link = open_link(spec, "controller", sc)
    rec = open_log(args, sc, "control", bus=spec.describe(), lockstep=str(args.lockstep))
    try:
        cycles = steps_for(sc, duration) if (duration is not None or args.lockstep) else None
        live = live_session(args, sc, rec, server, total=cycles)
        outcome = logged(
            rec,
            sc,
            lambda hooks: control(
                sc,
                link,
                args.lockstep,
                cycles,
                stop,
                args.realtime,
                args.cpu,
                **hooks,
            ),
            cycles,
            live,
        )
    finally:
        link.shutdown()
    return finish_run(sc, outcome, rec, args.allow_skip, spec, live)
