"""The ``hil`` command line. Every user mistake is one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from firmware_model import CONTROLLERS, ParamError
from hil import __version__
from hil.errors import UserError

EXIT_USAGE = 2


def _sim(args: argparse.Namespace) -> int:
    from hil.config import load_scenario
    from hil.metrics import evaluate, format_criteria, format_phase_table, phase_table
    from hil.simulate import simulate

    scenarios = [load_scenario(p) for p in args.config]
    runs = []
    for sc in scenarios:
        names = list(CONTROLLERS) if args.compare else [args.controller or sc.controller]
        if args.compare:
            missing = [n for n in names if n not in sc.controller_tables]
            if missing:
                raise UserError(f"{sc.path}: --compare needs a [controller.{missing[0]}] table")
        runs += [(sc, name, simulate(sc, name, codec=args.codec)) for name in names]
    failed = False
    for sc, name, trace in runs:
        print(format_phase_table(phase_table(trace, sc.fault.phases(sc.duration)), title=f"== {trace.label}"))
        results = evaluate(trace, sc.criteria_for(name))
        if results:
            print("criteria:")
            print(format_criteria(results))
            failed = failed or not all(r.passed for r in results)
        print()
    if args.out:
        if len(runs) == 1:
            runs[0][2].write_csv(args.out)
            print(f"wrote {args.out}")
        else:
            from pathlib import Path

            base = Path(args.out)
            for sc, name, trace in runs:
                out = base.with_name(f"{base.stem}_{sc.path.stem}_{name}{base.suffix}")
                trace.write_csv(out)
                print(f"wrote {out}")
    if args.plot:
        from hil.plotting import plot_fig3

        plot_fig3([r[2] for r in runs], args.plot, title=", ".join(str(s.path.name) for s in scenarios))
        print(f"wrote {args.plot}")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop bridge for the ANNEFTCS fault-tolerant controller "
        "(sliding mode control with an on-line RBF estimator of the fault change rate).",
        epilog="Exit codes: 0 success, 1 pass criteria failed, 2 usage or configuration error.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "sim",
        help="offline closed-loop simulation (no bus)",
        description="Simulate the closed loop of a scenario offline: the plant integrated with RK4 "
        "under zero-order hold, the firmware controller at Ts. Prints a per-fault-phase table and "
        "the scenario's pass criteria; exit 1 if one fails.",
    )
    sim.add_argument("config", nargs="+", help="scenario TOML file(s); several are overlaid in --plot")
    sim.add_argument("--controller", choices=CONTROLLERS, help="override [run] controller")
    sim.add_argument(
        "--compare", action="store_true", help="run both ANNEFTCS and ISMC on the same plant and fault"
    )
    sim.add_argument("--codec", action="store_true", help="pass states and commands through the CAN codec")
    sim.add_argument("--out", metavar="FILE.csv", help="write every sample to CSV")
    sim.add_argument("--plot", metavar="FILE.png", help="draw fault, y, x2, u, s over time (paper Fig. 3)")
    sim.set_defaults(func=_sim)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, ParamError) as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Output piped into e.g. `head`: stop quietly, as other Unix tools do.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
