"""``hil sim``: the closed loop offline (no bus), its phase table and criteria; ``--compare``, ``--codec``, ``--log``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_model import CONTROLLERS
from hil.cli.common import CONFIG_HELP, add_allow_skip, plot_format, said, writable_file, writing
from hil.errors import UserError
from hil.exitcodes import EPILOG, criteria_exit_code, no_criteria_notice


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="offline closed-loop simulation (no bus)",
        description="Simulate the closed loop of a scenario offline: the plant integrated with RK4 "
        "under zero-order hold, the firmware controller at Ts. Prints a per-fault-phase table and "
        "the scenario's pass criteria, then how many were judged; exit 1 if one fails. Bus and timing "
        "criteria (overruns, lost_frames, ...) are not judged: there is no bus in a simulation; nor "
        "are criteria whose window lies beyond [run] duration.",
        epilog=EPILOG,
    )
    p.add_argument("config", nargs="+", help=f"{CONFIG_HELP}; several are overlaid in --plot")
    p.add_argument("--controller", choices=CONTROLLERS, help="override [run] controller")
    p.add_argument(
        "--compare", action="store_true", help="run both ANNEFTCS and ISMC on the same plant and fault"
    )
    p.add_argument(
        "--codec",
        nargs="?",
        const="can",
        choices=("can", "mavlink"),
        help="pass states and commands through a transport's codec, as on the link: can (the "
        "default when given alone: the scenario's frame layout) or mavlink (float32, the roll "
        "quaternion, u_scale); a HIL run in lockstep is bit-identical to it",
    )
    p.add_argument("--out", metavar="FILE.csv", help="write every sample to CSV")
    p.add_argument("--plot", metavar="FILE.png", help="draw fault, y, x2, u, s over time (paper Fig. 3)")
    p.add_argument("--log", metavar="FILE.mcap", help="write an MCAP log in the layout of a HIL run")
    add_allow_skip(p)
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.scenario.config import load_scenario
    from hil.scenario.criteria import evaluate_sim, sim_summary
    from hil.sim.simulate import simulate

    scenarios = [load_scenario(p) for p in args.config]
    for option, value in (("--out", args.out), ("--plot", args.plot), ("--log", args.log)):
        if value:
            if option == "--plot":
                plot_format(value)
            writable_file(option, Path(value), args.config)
    runs = []
    for sc in scenarios:
        names = list(CONTROLLERS) if args.compare else [args.controller or sc.controller]
        if args.compare:
            missing = [n for n in names if n not in sc.controller_tables]
            if missing:
                raise UserError(f"{sc.path}: --compare needs a [controller.{missing[0]}] table")
        for name in names:
            if args.log:
                from hil.log.runlog import open_run_log

                if len(scenarios) > 1 or len(names) > 1:
                    raise UserError("--log takes one config and one controller (no --compare)")
                rec = open_run_log(
                    sc,
                    Path(args.log),
                    controller=name,
                    run_kind="sim",
                    bus="none (simulation)",
                    codec=str(args.codec or False),
                )
                try:
                    trace = simulate(
                        sc,
                        name,
                        codec=args.codec,
                        on_cycle=rec.cycle,
                        on_frame=rec.frame if args.codec else None,
                    )
                finally:
                    rec.close({"simulation": True, "controller": name})
                print(f"wrote {args.log}")
            else:
                trace = simulate(sc, name, codec=args.codec)
            runs.append((sc, name, trace))
    checked = []
    for sc, name, trace in runs:
        results = evaluate_sim(sc, name, trace)  # no bus: bus metrics, and windows past the end, skip
        print(sim_summary(sc, trace, results))
        if not results:
            print(no_criteria_notice(sc.path, name), file=sys.stderr)
        checked += results
        print()
    if args.out:
        if len(runs) == 1:
            with writing(f"--out {args.out}"):
                runs[0][2].write_csv(args.out)
            print(f"wrote {args.out}")
        else:
            base = Path(args.out)
            for sc, name, trace in runs:
                out = base.with_name(f"{base.stem}_{sc.path.stem}_{name}{base.suffix}")
                with writing(f"--out {out}"):
                    trace.write_csv(out)
                print(f"wrote {out}")
    if args.plot:
        from hil.diagnose.plots import plot_fig3

        with writing(f"--plot {args.plot}"):
            plot_fig3([r[2] for r in runs], args.plot, title=", ".join(str(s.path.name) for s in scenarios))
        print(f"wrote {args.plot}")
    return said(criteria_exit_code(checked, args.allow_skip))
