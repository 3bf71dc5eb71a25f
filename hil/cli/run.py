"""``hil run``: the plant emulator as a child process and the controller against it over the bus."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from hil.cli.common import (
    add_allow_skip,
    add_bus_args,
    add_clock_arg,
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
    with_plant_clock,
)
from hil.exitcodes import ALL_SKIPPED, EPILOG, FAILED, OK

if TYPE_CHECKING:
    from hil.links.open import LinkSpec
    from hil.nodes.plantproc import PlantProcess
    from hil.scenario.config import Scenario


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="closed-loop HIL run: plant emulator process + controller over a CAN bus",
        description="Start the plant emulator as a child process (a thread on the virtual bus), run "
        "the controller against it over the bus, stop both, print the per-phase error table, timing "
        "and frame statistics. Exit 0 when the scenario's pass criteria hold, 1 when one fails, "
        "2 on a usage, configuration or bus error, 3 when every criterion was skipped, 130 when "
        "interrupted (after the safe command).",
        epilog=EPILOG,
    )
    add_bus_args(p, "auto")
    add_rt_args(p)
    add_log_args(p)
    add_allow_skip(p)
    add_clock_arg(p, "--plant-clock-ppm")
    add_live_arg(p)
    p.add_argument(
        "--firmware",
        choices=("sil", "pil"),
        help="run the C firmware (firmware/: the controller core and the node around it) in hil's "
        "place, and hil's plant emulator against it over python-can's slcan interface: the plant's "
        "side as hil plant judges it (its log, criteria, summary and exit codes). sil: a host program "
        "(gcc), an SLCAN device on a free loopback port; real time unless --lockstep. pil: the image "
        "for QEMU's mps2-an500 Cortex-M7 (arm-none-eabi-gcc, qemu-system-arm), its UART on loopback; "
        "lockstep unless --no-lockstep, instructions per control step counted (-icount). Each is "
        "built when missing or older than a source. Built-in scenarios only (their generated parameters)",
    )
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.links.open import preflight

    if args.firmware is not None:
        from hil.cli import firmware

        firmware.check_options(args)
        return firmware.run(args, with_plant_clock(bus_scenario(args), args.plant_clock_ppm))
    sc = with_plant_clock(bus_scenario(args), args.plant_clock_ppm)
    duration = args.duration
    spec = bus_spec(args)
    preflight(spec)
    plant = None
    if not spec.in_process:
        # The plant child starts now, held until the loop is ready: its interpreter and imports
        # overlap this process's own (the bus, the log, the controller), not follow them.
        from hil.cli import main
        from hil.nodes.plantproc import PlantProcess, plant_cpu

        plant = PlantProcess(sc, spec, args.lockstep, duration, args.realtime, plant_cpu(args.cpu), entry=main)
        plant.spawn()
    try:
        return _run(args, sc, spec, duration, plant)
    finally:
        if plant is not None:
            plant.terminate()  # a child held or still running after an error here


def _run(
    args: argparse.Namespace, sc: Scenario, spec: LinkSpec, duration: float | None, plant: PlantProcess | None
) -> int:
    from hil.nodes.runner import run_hil, steps_for

    if args.realtime and spec.in_process:
        print(
            "hil: warning: --realtime with the in-process virtual bus: the plant thread shares the "
            "interpreter with the prioritised loop and may starve; use vcan0 or udp for real-time runs",
            file=sys.stderr,
        )
    server = start_live(args, is_mavlink(args))
    rec = open_log(args, sc, "run", bus=spec.describe(), lockstep=str(args.lockstep))
    live = live_session(args, sc, rec, server, total=steps_for(sc, duration))
    outcome, plant_code = logged(
        rec,
        sc,
        lambda hooks: run_hil(sc, spec, args.lockstep, duration, args.realtime, args.cpu, hooks=hooks, plant=plant),
        steps_for(sc, duration),
        live,
    )
    code = finish_run(sc, outcome, rec, args.allow_skip, spec, live)
    if plant_code not in (0, -15) and code in (OK, ALL_SKIPPED):
        print(f"hil: the plant emulator exited with code {plant_code}", file=sys.stderr)
        return FAILED
    return code
