"""``hil report``: figures, metrics.md/json and report.html of one or more logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import ensure_directory, load_log, log_sets, writing
from hil.errors import UserError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="figures and metrics of one or more logs",
        description="Write to DIR: fig3.png (fault f with each run's fault estimate, y, x2, u, s; several "
        "logs overlaid), fault.png (fault estimate over f; fhat over f', f' analytic from the attached "
        "scenario's fault profile, else by differences of the recorded f), modes.png (mode timeline), "
        "lateness.png (wake-lateness histogram); every time plot shades SAFE cycles and marks overrun "
        "(skipped) cycles in red; legends name scenario, bus and mode (lockstep / real time / sim) from "
        "the log's metadata. metrics.md and metrics.json: PASS/FAIL of every criterion (the run "
        "summary's, else evaluated from the cycles with the attached scenario), overruns, SAFE cycles, "
        "lost and rejected frames by reason, per fault phase max |y|, RMS y, RMS fault-estimate error, "
        "total variation of u, frame and timing statistics, and the events. The frame statistics count "
        "the transport the run used: CAN frames, or MAVLink packets (then also per message name). "
        "report.html: all of it in one self-contained page (figures embedded, no external resources) "
        "for CI artefacts.",
    )
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="MCAP logs; the files of a split log (or a directory, glob or base name) are one run",
    )
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    ensure_directory("-o", Path(args.out))  # before importing matplotlib: a mistake is told at once
    from hil.diagnose.replay import scenario_from_log
    from hil.diagnose.report import NEEDS, ReportLog, log_start_ns, write_report
    from hil.log.reader import check_cycles
    from hil.log.sets import read_in_order
    from hil.scenario.criteria import clip_phases

    logs = []
    for logset in log_sets(args.logs):
        cycles: list[dict] = []
        frames: list[dict] = []
        events: list[dict] = []
        summary = None
        complete, first, problems = True, None, []
        for _seg, contents, _gap in read_in_order(logset, lambda path: load_log(str(path)), problems):
            check_cycles(contents, NEEDS)
            cycles += contents.cycles
            frames += contents.frames + contents.mavlink  # the run's transport filled one of them
            events += contents.events
            # a split run's earlier files hold only their own counts; the last one the run's summary
            if contents.summary and any(not k.startswith("log_") for k in contents.summary):
                summary = contents.summary
            complete = complete and contents.complete
            first = first or contents
        for why in problems:
            print(f"hil: warning: {why}", file=sys.stderr)
        phases = [(0.0, cycles[-1]["t"] + 1e-9)] if cycles else []
        sc = None
        try:
            sc = scenario_from_log(first.attachments, logset.paths[0])
            # the phases the run reached (a --duration run ends before the scenario does)
            phases = sc.fault.phases(sc.duration)
            if cycles:
                phases = clip_phases(phases, cycles[-1]["t"] + sc.ts)
        except UserError as exc:
            print(f"hil: warning: {exc}; reporting the whole run as one phase", file=sys.stderr)
        label = logset.label + ("" if complete and not problems else " (unfinished)")
        logs.append(
            ReportLog(
                label,
                cycles,
                frames,
                phases,
                metadata=first.metadata,
                events=events,
                summary=summary,
                scenario=sc,
                start_ns=log_start_ns(logset.paths[0]),
            )
        )
    with writing(f"-o {args.out}"):
        files = write_report(logs, Path(args.out))
    for name, f in files.items():
        print(f"wrote {f}  ({name})")
    return 0
