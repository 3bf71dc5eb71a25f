"""``hil test``: scenarios as a test suite in lockstep, one table, JUnit XML for CI."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.cli.common import CONFIG_HELP, add_allow_skip, bus_spec, checked_duration, is_mavlink, said
from hil.errors import UserError
from hil.exitcodes import EPILOG
from hil.links.can.busopts import add_bus_arguments


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "test",
        help="run scenarios as a test suite in lockstep: one table, JUnit XML for CI",
        description="Validate every scenario given (files, or directories: their *.toml files "
        "sorted), then run each in lockstep on the bus as 'hil run --lockstep' does, one after the "
        "other; a line on stderr as each starts and ends, then one table of every criterion "
        "(measured, limit, PASS/FAIL/SKIP) and a total. A run that fails (peer lost, plant crash) "
        "is an error of that scenario; the others still run.",
        epilog=EPILOG,
    )
    p.add_argument(
        "paths", nargs="+", metavar="PATH", help=f"{CONFIG_HELP}, or a directory of scenario files"
    )
    add_bus_arguments(p, "auto")
    p.add_argument(
        "--duration", type=float, metavar="S", help="run length in s (default: each scenario's)"
    )
    p.add_argument(
        "--junit", metavar="FILE.xml", help="write a JUnit XML report (one testsuite per scenario)"
    )
    p.add_argument(
        "--log-dir", metavar="DIR", help="write one MCAP log per scenario to DIR (default: none)"
    )
    p.add_argument(
        "--firmware",
        choices=("sil", "pil"),
        help="run each scenario against the C firmware as 'hil run --firmware ... --lockstep' does: sil "
        "a host program, pil on QEMU's emulated Cortex-M7; criteria judged on the plant's side, the "
        "logs the plant's. Scenarios that agree with a built-in in what the firmware was generated from",
    )
    add_allow_skip(p)
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.campaign.junit import check_writable, write_junit
    from hil.campaign.suite import format_table, load_scenarios, run_suite, suite_exit_code
    from hil.links.open import preflight

    duration = checked_duration(args)
    scenarios = load_scenarios(args.paths)  # all of them, before anything runs
    for sc in scenarios:  # hil test runs in lockstep
        if not is_mavlink(args):
            sc.hil.check_lockstep(sc.path)
    junit = Path(args.junit) if args.junit else None
    if junit is not None:
        check_writable(junit)
    if args.firmware is not None:
        from hil.firmware.program import TARGETS, builtin_name

        if args.bus != "auto":
            raise UserError(f"--firmware {args.firmware}: --bus does not apply (the bus is the firmware's SLCAN socket)")
        for sc in scenarios:  # each must run on parameters the firmware carries, before any runs
            builtin_name(sc, TARGETS[args.firmware])
        spec, where = None, f"firmware {args.firmware}"
    else:
        spec = bus_spec(args)
        preflight(spec)
        where = str(spec)
    runs = run_suite(scenarios, spec, duration, Path(args.log_dir) if args.log_dir else None, firmware=args.firmware)
    print(format_table(runs))
    if junit is not None:
        write_junit(runs, junit, where, duration)
        print(f"wrote {junit}")
    return said(suite_exit_code(runs, args.allow_skip))
