"""The ``hil`` command line. Every user mistake is one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

from firmware_model import CONTROLLERS, ModelError, ParamError
from hil import __version__
from hil.errors import BusDown, UserError
from hil.exitcodes import (
    ALL_SKIPPED,
    BUS_DOWN,
    EPILOG,
    FAILED,
    INTERRUPTED,
    OK,
    USAGE,
    all_skipped_notice,
    criteria_exit_code,
    no_criteria_notice,
)
from hil.links.can.busopts import add_bus_arguments

EXIT_USAGE = USAGE


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one ``hil: error:`` line like every other mistake."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"hil: error: {message} (see '{self.prog} --help')\n")


def _writable_file(option: str, path: Path, inputs: Sequence[str | Path] = ()) -> None:
    """Refuse, before any work is done, an output file that cannot be written or that is
    one of the command's ``inputs`` (writing it would destroy what is being read).

    A missing parent directory is created (as for logs and figures); the file itself is
    probed by opening it for appending, and removed again if the probe created it.
    """
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory, not a file")
    if path.exists() and any(Path(i).exists() and path.samefile(i) for i in inputs):
        raise UserError(f"{option} {path}: is an input of this command; writing it would destroy it")
    _directory(option, path.parent, named=path)
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot write: {exc.strerror or exc}") from None
    if not existed:
        path.unlink()


def _directory(option: str, path: Path, named: Path | None = None) -> None:
    """Make sure ``path`` is a directory (creating it and its parents); one line if it cannot be.

    ``named`` is the path the user gave, when ``path`` is only its parent.
    """
    named = named or path
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise UserError(
                    f"{option} {named}: {'' if p == named else f'{p} '}is a file, not a directory"
                )
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{option} {named}: cannot create directory {path}: {exc.strerror or exc}") from None


def _sim(args: argparse.Namespace) -> int:
    from hil.scenario.config import load_scenario
    from hil.scenario.criteria import evaluate, format_criteria, format_phase_table, phase_table
    from hil.sim.simulate import simulate

    scenarios = [load_scenario(p) for p in args.config]
    for option, value in (("--out", args.out), ("--plot", args.plot), ("--log", args.log)):
        if value:
            if option == "--plot":
                _plot_format(value)
            _writable_file(option, Path(value), args.config)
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
        print(format_phase_table(phase_table(trace, sc.fault.phases(sc.duration)), title=f"== {trace.label}"))
        results = evaluate(trace, sc.criteria_for(name))  # no run figures: bus metrics skip
        if results:
            print("criteria:")
            print(format_criteria(results))
        else:
            print(no_criteria_notice(sc.path, name), file=sys.stderr)
        checked += results
        print()
    if args.out:
        if len(runs) == 1:
            with _writing(f"--out {args.out}"):
                runs[0][2].write_csv(args.out)
            print(f"wrote {args.out}")
        else:
            base = Path(args.out)
            for sc, name, trace in runs:
                out = base.with_name(f"{base.stem}_{sc.path.stem}_{name}{base.suffix}")
                with _writing(f"--out {out}"):
                    trace.write_csv(out)
                print(f"wrote {out}")
    if args.plot:
        from hil.diagnose.plots import plot_fig3

        with _writing(f"--plot {args.plot}"):
            plot_fig3([r[2] for r in runs], args.plot, title=", ".join(str(s.path.name) for s in scenarios))
        print(f"wrote {args.plot}")
    return _said(criteria_exit_code(checked, args.allow_skip))


def _said(code: int) -> int:
    """``code``, with a line on stderr when it is the all-skipped one (which looks like a pass)."""
    if code == ALL_SKIPPED:
        print(all_skipped_notice(), file=sys.stderr)
    return code


@contextmanager
def _writing(what: str) -> Iterator[None]:
    """An output that fails while it is written (disk full, ...) is one line too."""
    try:
        yield
    except OSError as exc:
        raise UserError(f"{what}: cannot write: {exc.strerror or exc}") from None


@contextmanager
def _naming_file(sc) -> Iterator[None]:
    """Prefix the scenario file to an error of its [plant] model (the node does not know it)."""
    from hil.sim.plant import PlantModelError

    try:
        yield
    except (ModelError, PlantModelError) as exc:
        raise UserError(f"{sc.path}: [plant]: {exc}") from exc


def _plot_format(path: str) -> None:
    """Refuse a figure format matplotlib cannot write, before the run rather than after it."""
    from matplotlib.backend_bases import FigureCanvasBase

    supported = sorted(FigureCanvasBase.get_supported_filetypes())
    ext = Path(path).suffix[1:]
    if ext.lower() not in supported:
        problem = f"unsupported format '{ext}'" if ext else "no file extension"
        raise UserError(f"--plot {path}: {problem}; supported: {', '.join(supported)}")


def _bus(args: argparse.Namespace):
    from hil.links.open import link_spec_from_args

    spec = link_spec_from_args(args)
    if spec.notice and getattr(args, "parent_pid", None) is None:  # a plant child: its parent said it
        print(spec.notice, file=sys.stderr)
    return spec


def _duration(args: argparse.Namespace) -> float | None:
    d = args.duration
    if d is not None and not (math.isfinite(d) and d > 0):
        raise UserError(f"--duration must be > 0 s and finite, got {d:g}")
    return d


def _check_duration(args: argparse.Namespace, sc) -> None:
    """A --duration that rounds to no cycle at all is a mistake, not a run to report on."""
    from hil.nodes.runner import steps_for

    if args.duration is None:
        return
    if not math.isfinite(args.duration / sc.ts):
        raise UserError(
            f"--duration {args.duration:g}: too long for Ts = {sc.ts:g} s in {sc.path} "
            "(the number of samples overflows)"
        )
    if steps_for(sc, args.duration) < 1:
        raise UserError(
            f"--duration {args.duration:g}: shorter than one sample period (Ts = {sc.ts:g} s in {sc.path})"
        )


def _cpu(args: argparse.Namespace, check_allowed: bool = True) -> int | None:
    cpu = args.cpu
    if cpu is None:
        return None
    if not args.realtime:
        raise UserError(f"--cpu {cpu}: only with --realtime (it pins the real-time loop)")
    if cpu < 0:
        raise UserError(f"--cpu {cpu}: expected a CPU number >= 0")
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if check_allowed and allowed is not None and cpu not in allowed:
        raise UserError(
            f"--cpu {cpu}: not a CPU this process may run on (allowed: {', '.join(map(str, sorted(allowed)))})"
        )
    return cpu


def _scenario(args: argparse.Namespace):
    """The scenario of a bus command; --duration and --cpu are checked first, and after loading."""
    from hil.scenario.config import load_scenario

    _duration(args)
    # The plant child of `hil run` is pinned to the CPU after the loop's, wrapping around
    # os.cpu_count(); whether it may use it is warned about there, as before.
    _cpu(args, check_allowed=getattr(args, "parent_pid", None) is None)
    sc = load_scenario(args.config)
    _check_duration(args, sc)
    if getattr(args, "lockstep", False) and not _is_mavlink(args):  # CAN lockstep needs acks in the layout
        sc.hil.check_lockstep(sc.path)
    return sc


def _is_mavlink(args: argparse.Namespace) -> bool:
    return getattr(args, "bus", "").partition(":")[0] == "mavlink"


def _plant(args: argparse.Namespace) -> int:
    from hil.nodes.runner import run_plant_process

    sc = _with_plant_clock(_scenario(args), args.clock_ppm)
    with _naming_file(sc):
        return run_plant_process(
            sc,
            _bus(args),
            args.lockstep,
            args.duration,
            args.parent_pid,
            args.realtime,
            args.cpu,
            args.ready_fd,
        )


def _with_plant_clock(sc, ppm: float | None):
    """The scenario with the emulator's clock error from the command line, if given."""
    if ppm is None:
        return sc
    if not abs(ppm) <= 10_000:
        raise UserError(f"clock error {ppm!r} ppm: expected a number from -10000 to 10000")
    from dataclasses import replace

    return replace(sc, hil=replace(sc.hil, plant_clock_ppm=ppm))


def _add_clock_arg(p: argparse.ArgumentParser, flag: str) -> None:
    p.add_argument(
        flag,
        type=float,
        metavar="PPM",
        help="real time: the plant emulator's clock runs this many ppm fast (+) or slow (-), as "
        "real hardware with its own crystal does ([hil] plant_clock_ppm; default 0)",
    )


def _open_log(args: argparse.Namespace, sc, kind: str, **extra):
    from hil.log.sets import parse_log_split

    split = parse_log_split(args.log_split) if args.log_split is not None else None
    if args.no_log:
        if split is not None:
            raise UserError("--log-split splits the log: it cannot go with --no-log")
        return None
    from hil.log.runlog import default_log_path, open_run_log

    path = Path(args.log) if args.log else default_log_path(sc, kind)
    _writable_file("--log", path, [args.config])
    run_kind = "lockstep" if getattr(args, "lockstep", False) else "realtime"
    return open_run_log(sc, path, split, run_kind=run_kind, **extra)


def _logged(rec, sc, work, total: int | None = None):
    """Run ``work(hooks)``; always close the log, with the summary or the error.

    An error of the scenario's model names its file; a user error also names the log, on
    its one line. With ``total`` cycles known, a progress bar follows the run on a terminal.
    """
    from hil.log.runlog import logged_run
    from hil.progress import ProgressBar

    on_cycle = None
    if total and sys.stderr.isatty():
        bar = ProgressBar("cycles")

        def on_cycle(record):
            bar(record["cycle"] + 1, total)

    with _naming_file(sc):
        return logged_run(rec, work, on_cycle)


def _finish(sc, outcome, rec, allow_skip: bool, bus: object) -> int:
    from hil.log.runlog import close_run_log
    from hil.nodes.runner import evaluate_run, summarize

    results = evaluate_run(sc, outcome)
    text, passed, data = summarize(sc, outcome, results)
    print(text)
    if rec is not None:
        close_run_log(rec, data)
        print(f"log: {rec.describe()}")
    if outcome.interrupted:
        return INTERRUPTED
    if outcome.bus_down:
        print(f"hil: error: bus '{bus}' {outcome.bus_down}", file=sys.stderr)
        return BUS_DOWN
    if not passed:
        return FAILED
    if not results:
        print(no_criteria_notice(sc.path, sc.controller), file=sys.stderr)
    return _said(criteria_exit_code(results, allow_skip))


def _control(args: argparse.Namespace) -> int:
    import threading

    from hil.links.open import open_link
    from hil.nodes.runner import control, install_stop_signals, steps_for

    sc = _scenario(args)
    duration = args.duration
    spec = _bus(args)
    stop = threading.Event()
    install_stop_signals(stop)
    link = open_link(spec, "controller", sc)
    rec = _open_log(args, sc, "control", bus=spec.describe(), lockstep=str(args.lockstep))
    try:
        cycles = steps_for(sc, duration) if (duration is not None or args.lockstep) else None
        outcome = _logged(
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
        )
    finally:
        link.shutdown()
    return _finish(sc, outcome, rec, args.allow_skip, spec)


def _run(args: argparse.Namespace) -> int:
    from hil.links.open import preflight
    from hil.nodes.runner import run_hil, steps_for

    sc = _with_plant_clock(_scenario(args), args.plant_clock_ppm)
    duration = args.duration
    spec = _bus(args)
    preflight(spec)
    if args.realtime and spec.in_process:
        print(
            "hil: warning: --realtime with the in-process virtual bus: the plant thread shares the "
            "interpreter with the prioritised loop and may starve; use vcan0 or udp for real-time runs",
            file=sys.stderr,
        )
    rec = _open_log(args, sc, "run", bus=spec.describe(), lockstep=str(args.lockstep))
    outcome, plant_code = _logged(
        rec,
        sc,
        lambda hooks: run_hil(sc, spec, args.lockstep, duration, args.realtime, args.cpu, hooks=hooks),
        steps_for(sc, duration),
    )
    code = _finish(sc, outcome, rec, args.allow_skip, spec)
    if plant_code not in (0, -15) and code in (OK, ALL_SKIPPED):
        print(f"hil: the plant emulator exited with code {plant_code}", file=sys.stderr)
        return FAILED
    return code


def _test(args: argparse.Namespace) -> int:
    from hil.campaign.junit import check_writable, write_junit
    from hil.campaign.suite import format_table, load_scenarios, run_suite, suite_exit_code
    from hil.links.open import preflight

    duration = _duration(args)
    scenarios = load_scenarios(args.paths)  # all of them, before anything runs
    for sc in scenarios:  # hil test runs in lockstep
        if not _is_mavlink(args):
            sc.hil.check_lockstep(sc.path)
    junit = Path(args.junit) if args.junit else None
    if junit is not None:
        check_writable(junit)
    spec = _bus(args)
    preflight(spec)
    runs = run_suite(scenarios, spec, duration, Path(args.log_dir) if args.log_dir else None)
    print(format_table(runs))
    if junit is not None:
        write_junit(runs, junit, str(spec), duration)
        print(f"wrote {junit}")
    return _said(suite_exit_code(runs, args.allow_skip))


def _scenarios(args: argparse.Namespace) -> int:
    from hil.scenario.config import builtin_scenarios, scenario_description

    found = builtin_scenarios()
    width = max(map(len, found), default=0)
    for name, path in found.items():
        print(f"{name:<{width}}  {scenario_description(path)}\n{'':<{width}}  {path}")
    return OK


#: Every CONFIG argument: a file, or a built-in scenario by name (``hil.scenario.config.scenario_file``).
CONFIG_HELP = "scenario TOML file, or the name of a built-in scenario (hil scenarios)"


def _add_bus_args(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("config", help=CONFIG_HELP)
    add_bus_arguments(p, default)
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="plant waits for the command answering each state (deterministic, for CI)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="run length in s (default: the scenario's)")


def _read_log(path: str, topics=None):
    from hil.log.reader import read_log

    contents = read_log(path, topics)
    if contents.warning:
        print(f"hil: warning: {contents.warning}", file=sys.stderr)
    return contents


def _log_sets(args: Sequence[str]):
    """The runs named (files, directories, globs, a split log's base name), each a ``LogSet``."""
    from hil.log.reader import read_metadata
    from hil.log.sets import Segment, expand, group

    return group([Segment.of(p, read_metadata(p)) for p in expand(args)])


def _replay_frames(args: argparse.Namespace, logset) -> int:
    """``hil replay --frames``: the node's whole decision chain from the recorded frames."""
    from hil.diagnose.framereplay import FramesMissing, frame_replay
    from hil.log.recorder import TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_MAVLINK, TOPIC_SUMMARY
    from hil.log.sets import read_in_order
    from hil.progress import ProgressBar

    topics = {TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_MAVLINK, TOPIC_SUMMARY}
    problems: list[str] = []
    cycles: list[dict] = []
    frames: list[dict] = []
    mavlink: list[dict] = []
    first = last = None
    for _seg, contents, gap in read_in_order(logset, lambda path: _read_log(str(path), topics), problems):
        if gap:
            break  # the node's state after missing files is unknown
        first = first or contents
        last = contents
        cycles += contents.cycles
        frames += contents.frames
        mavlink += contents.mavlink
    assert first is not None and last is not None
    try:
        result = frame_replay(
            cycles,
            frames,
            mavlink,
            first.attachments,
            first.metadata,
            logset.paths[0],
            args.set or (),
            complete=last.complete and not problems,
            summary=last.summary,
            progress=ProgressBar("replay --frames"),
        )
    except FramesMissing as exc:
        raise UserError(str(exc)) from None
    unfinished = "" if last.complete else " (log unfinished: replayed the cycles it holds)"
    files = "" if len(logset.segments) == 1 else f" in {len(logset.segments)} files"
    print(f"{result.describe()}{files}{unfinished}")
    for p in problems:
        print(f"incomplete set: {p}")
    return 0 if result.ok and not problems else 1


def _replay(args: argparse.Namespace) -> int:
    from hil.diagnose.replay import NEEDS, NEEDS_WHEN_STEPPED, Replayer, scenario_from_log
    from hil.log.reader import check_cycles
    from hil.log.recorder import TOPIC_CYCLE, TOPIC_SUMMARY
    from hil.log.sets import read_in_order
    from hil.progress import ProgressBar

    sets = _log_sets(args.logs)
    if len(sets) != 1:
        raise UserError(f"hil replay takes one run; the logs given are {len(sets)} runs: replay each alone")
    [logset] = sets
    if args.closed_loop and getattr(args, "frames", False):
        raise UserError("--closed-loop and --frames: choose one (a what-if re-simulates; --frames replays the recorded frames)")
    if args.closed_loop:
        return _said(_what_if(logset, args.set or ()))
    if getattr(args, "frames", False):
        return _replay_frames(args, logset)
    n = len(logset.segments)
    problems: list[str] = []
    replayer = None
    unfinished = ""
    read = lambda path: _read_log(str(path), {TOPIC_CYCLE, TOPIC_SUMMARY})  # noqa: E731
    for seg, contents, gap in read_in_order(logset, read, problems):
        if gap:
            break  # the controller's state after missing cycles is unknown: nothing more to compare
        check_cycles(contents, NEEDS, NEEDS_WHEN_STEPPED)
        if replayer is None:
            sc = scenario_from_log(contents.attachments, seg.path, args.set or ())
            replayer = Replayer(sc, contents.metadata.get("controller") or None)
        label = "replay" if n == 1 else f"replay {seg.path.name}"
        if not contents.complete:
            unfinished = " (log unfinished: replayed the cycles it holds)"
        with _naming_file(replayer.scenario):
            fed = replayer.feed(contents.cycles, progress=ProgressBar(label))
        if not fed:
            break
    assert replayer is not None
    result = replayer.result
    files = "" if n == 1 else f" in {n} files"
    if result.cycles == 0:
        print(f"0/0 cycles: the log holds no cycle records{unfinished}")
    elif result.divergence is not None:
        print(
            f"{result.identical}/{result.cycles} cycles bit-identical{files}, then "
            f"{result.divergence.describe()}{unfinished}"
        )
    else:
        print(f"{result.identical}/{result.cycles} cycles bit-identical{files}{unfinished}")
    for p in problems:
        print(f"incomplete set: {p}")
    return 0 if result.ok and not problems else 1


def _what_if(logset, overrides: Sequence[str]) -> int:
    """``hil replay --closed-loop``: re-simulate with ``overrides``, criteria beside the recorded run's."""
    from hil.diagnose.whatif import format_what_if, what_if
    from hil.log.recorder import TOPIC_CYCLE, TOPIC_SUMMARY
    from hil.log.sets import read_in_order

    problems: list[str] = []
    cycles: list[dict] = []
    first, summary = None, None
    read = lambda path: _read_log(str(path), {TOPIC_CYCLE, TOPIC_SUMMARY})  # noqa: E731
    for seg, contents, _gap in read_in_order(logset, read, problems):
        first = first or (seg, contents)
        cycles += contents.cycles
        if contents.summary is not None and "criteria" in contents.summary:
            summary = contents.summary  # a split log's last file has the run's
    for why in problems:
        print(f"hil: warning: {why}", file=sys.stderr)
    assert first is not None
    seg, contents = first
    result = what_if(
        contents.attachments, seg.path, overrides, contents.metadata.get("controller") or None, summary, cycles
    )
    print(format_what_if(result))
    if not result.rows:
        print(no_criteria_notice(result.scenario.path, result.controller), file=sys.stderr)
    return criteria_exit_code(result.results)


def _report(args: argparse.Namespace) -> int:
    _directory("-o", Path(args.out))  # before importing matplotlib: a mistake is told at once
    from hil.diagnose.replay import scenario_from_log
    from hil.diagnose.report import NEEDS, ReportLog, log_start_ns, write_report
    from hil.log.reader import check_cycles
    from hil.log.sets import read_in_order

    logs = []
    for logset in _log_sets(args.logs):
        cycles: list[dict] = []
        frames: list[dict] = []
        events: list[dict] = []
        summary = None
        complete, first, problems = True, None, []
        for _seg, contents, _gap in read_in_order(logset, lambda path: _read_log(str(path)), problems):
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
            phases = sc.fault.phases(sc.duration)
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
    with _writing(f"-o {args.out}"):
        files = write_report(logs, Path(args.out))
    for name, f in files.items():
        print(f"wrote {f}  ({name})")
    return 0


def _export(args: argparse.Namespace) -> int:
    from hil.diagnose.export import export_log

    suffix = {"csv": ".csv", "asc": ".asc", "blf": ".blf", "log": ".log", "tlog": ".tlog"}.get(
        args.format, ""
    )
    out = Path(args.out) if args.out else Path(args.log).with_suffix(suffix)
    _writable_file("-o" if args.out else "default output", out, [args.log])
    contents = _read_log(args.log)  # any record exports, as it is
    export_log(contents, args.format, out)
    if args.format == "csv":
        print(f"wrote {out} ({len(contents.cycles)} cycles)")
    elif args.format == "tlog":
        from hil.diagnose.export import tlog_packets

        n = len(tlog_packets(contents))
        left = len(contents.mavlink) - n
        print(f"wrote {out} ({n} MAVLink packets" + (f"; {left} framing rejects left out)" if left else ")"))
    else:
        print(f"wrote {out} ({len(contents.frames)} frames)")
    return 0


def _add_log_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--log", metavar="FILE.mcap", help="MCAP log of the run (default runs/<time>-<config>.mcap)"
    )
    p.add_argument("--no-log", action="store_true", help="do not write a log")
    p.add_argument(
        "--log-split",
        metavar="DURATION|SIZE",
        help="start a new log file every DURATION of run (30s, 15m, 1h) or at SIZE (100MB): "
        "FILE-0001.mcap, FILE-0002.mcap, ..., each a whole log (hil replay/report take the set)",
    )


def _add_allow_skip(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--allow-skip",
        action="store_true",
        help="exit 0, not 3, when every criterion was skipped (e.g. a --duration shorter than their windows)",
    )


def _add_rt_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--realtime", action="store_true", help="ask for SCHED_FIFO, mlockall (warns where not permitted)"
    )
    p.add_argument(
        "--cpu",
        type=int,
        metavar="N",
        help="with --realtime: pin the loop to CPU N (hil run pins the plant emulator to N+1)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="hil",
        description="Hardware-in-the-loop bridge for the ANNEFTCS fault-tolerant controller "
        "(sliding mode control with an on-line RBF estimator of the fault change rate).",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "sim",
        help="offline closed-loop simulation (no bus)",
        description="Simulate the closed loop of a scenario offline: the plant integrated with RK4 "
        "under zero-order hold, the firmware controller at Ts. Prints a per-fault-phase table and "
        "the scenario's pass criteria; exit 1 if one fails. Bus and timing criteria (overruns, "
        "lost_frames, ...) are skipped: there is no bus in a simulation.",
        epilog=EPILOG,
    )
    sim.add_argument("config", nargs="+", help=f"{CONFIG_HELP}; several are overlaid in --plot")
    sim.add_argument("--controller", choices=CONTROLLERS, help="override [run] controller")
    sim.add_argument(
        "--compare", action="store_true", help="run both ANNEFTCS and ISMC on the same plant and fault"
    )
    sim.add_argument(
        "--codec",
        nargs="?",
        const="can",
        choices=("can", "mavlink"),
        help="pass states and commands through a transport's codec, as on the link: can (the "
        "default when given alone: the scenario's frame layout) or mavlink (float32, the roll "
        "quaternion, u_scale); a HIL run in lockstep is bit-identical to it",
    )
    sim.add_argument("--out", metavar="FILE.csv", help="write every sample to CSV")
    sim.add_argument("--plot", metavar="FILE.png", help="draw fault, y, x2, u, s over time (paper Fig. 3)")
    sim.add_argument("--log", metavar="FILE.mcap", help="write an MCAP log in the layout of a HIL run")
    _add_allow_skip(sim)
    sim.set_defaults(func=_sim)

    from hil.campaign.sweep import add_parser as add_sweep_parser  # numpy-free until it runs

    add_sweep_parser(sub, CONFIG_HELP)

    run = sub.add_parser(
        "run",
        help="closed-loop HIL run: plant emulator process + controller over a CAN bus",
        description="Start the plant emulator as a child process (a thread on the virtual bus), run "
        "the controller against it over the bus, stop both, print the per-phase error table, timing "
        "and frame statistics. Exit 0 when the scenario's pass criteria hold, 1 when one fails, "
        "2 on a usage, configuration or bus error, 3 when every criterion was skipped, 130 when "
        "interrupted (after the safe command).",
        epilog=EPILOG,
    )
    _add_bus_args(run, "auto")
    _add_rt_args(run)
    _add_log_args(run)
    _add_allow_skip(run)
    _add_clock_arg(run, "--plant-clock-ppm")
    run.set_defaults(func=_run)

    test = sub.add_parser(
        "test",
        help="run scenarios as a test suite in lockstep: one table, JUnit XML for CI",
        description="Validate every scenario given (files, or directories: their *.toml files "
        "sorted), then run each in lockstep on the bus as 'hil run --lockstep' does, one after the "
        "other; a line on stderr as each starts and ends, then one table of every criterion "
        "(measured, limit, PASS/FAIL/SKIP) and a total. A run that fails (peer lost, plant crash) "
        "is an error of that scenario; the others still run.",
        epilog=EPILOG,
    )
    test.add_argument(
        "paths", nargs="+", metavar="PATH", help=f"{CONFIG_HELP}, or a directory of scenario files"
    )
    add_bus_arguments(test, "auto")
    test.add_argument(
        "--duration", type=float, metavar="S", help="run length in s (default: each scenario's)"
    )
    test.add_argument(
        "--junit", metavar="FILE.xml", help="write a JUnit XML report (one testsuite per scenario)"
    )
    test.add_argument(
        "--log-dir", metavar="DIR", help="write one MCAP log per scenario to DIR (default: none)"
    )
    _add_allow_skip(test)
    test.set_defaults(func=_test)

    control = sub.add_parser(
        "control",
        help="the controller node alone, attached to a bus (vcan0, can0, ...)",
        description="Read PlantState, run the firmware controller, send ActuatorCommand and "
        "ControllerStatus every Ts. Without --duration it runs until SIGINT/SIGTERM, then sends the "
        "safe command. A stale state (older than [hil] max_state_age, default 3 Ts) puts it in SAFE.",
        epilog=EPILOG,
    )
    _add_bus_args(control, "auto")
    _add_rt_args(control)
    _add_log_args(control)
    _add_allow_skip(control)
    control.set_defaults(func=_control)

    plant = sub.add_parser(
        "plant",
        help="the plant emulator alone, publishing PlantState and FaultTruth every Ts",
        description="Integrate the scenario's plant and fault, publish state every Ts, apply the newest "
        "valid ActuatorCommand (zero-order hold); without a valid command for [hil] command_timeout "
        "(default 3 Ts) apply the safe command and flag it.",
    )
    _add_bus_args(plant, "auto")
    _add_rt_args(plant)
    _add_clock_arg(plant, "--clock-ppm")
    plant.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    plant.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)  # hil run's ready pipe
    plant.set_defaults(func=_plant)

    scen = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios (the paper's), which CONFIG may name",
        description="List the scenarios installed with the package: name, the first comment line of "
        "the file, and its path. Every command taking a scenario file takes such a name too "
        "(e.g. 'hil run paper_sec5_2'); an existing file of that name wins.",
    )
    scen.set_defaults(func=_scenarios)

    rp = sub.add_parser(
        "replay",
        help="prove a log is explained by the firmware model: replay it bit for bit",
        description="Rebuild the controller from the log's attached config, feed it the recorded inputs "
        "cycle by cycle (SAFE cycles included) and compare with the recorded outputs and commands. "
        "Prints 'N/N cycles bit-identical' (exit 0) or the first divergent cycle with both values and "
        "its inputs (exit 1).",
    )
    rp.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="MCAP log of hil run / control / sim --log; or the files of a split log (--log-split), "
        "a directory or glob of them, or their base name: replayed in order as one run",
    )
    rp.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config value before replaying, e.g. controller.anneftcs.k=14 (repeatable); "
        "a key the scenario format does not know, or of a controller the run did not use, is refused "
        "(exit 2), and so are keys that change what the recorded inputs mean (run.ts, run.substeps, "
        "run.x0, run.duration, run.controller, plant.*, fault.*) unless --closed-loop",
    )
    rp.add_argument(
        "--closed-loop",
        action="store_true",
        help="what-if: re-simulate plant and fault from the attached scenario with the --set changes "
        "(as hil sim) and print its criteria beside the recorded run's (from the log's summary, else "
        "computed from its cycle records); exit 0 when the what-if passes, 1 when a criterion fails, "
        "3 when every criterion was skipped. Without --set: the recorded scenario as is",
    )
    rp.add_argument(
        "--frames",
        action="store_true",
        help="replay the whole decision chain from the raw frames: the log's received frames through the "
        "node's own port (E2E, plausibility), supervisor and firmware, its sent frames compared byte for byte "
        "('N/N commands byte-identical, modes identical'); about 30x real time. Without it: the firmware "
        "model alone, from the cycle records (several hundred times real time)",
    )
    rp.set_defaults(func=_replay)

    rep = sub.add_parser(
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
    rep.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="MCAP logs; the files of a split log (or a directory, glob or base name) are one run",
    )
    rep.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    rep.set_defaults(func=_report)

    ex = sub.add_parser(
        "export",
        help="cycle records to CSV, raw CAN frames to ASC / BLF / candump log, MAVLink packets to tlog",
        description="Export a log for other tools: 'csv' writes the cycle records; 'asc' (Vector ASC), "
        "'blf' (Vector BLF) and 'log' (can-utils candump) write every raw CAN frame through python-can's "
        "own writers, in recorded order; 'tlog' writes the MAVLink packets as a telemetry log "
        "(QGroundControl, MAVProxy, pymavlink's mavlogdump.py, MAVExplorer): each an 8-byte big-endian "
        "microsecond UNIX timestamp (when the bridge read or wrote it), then its bytes, in recorded "
        "order. The tlog holds every packet sent and every packet received, refused ones included "
        "(bad signature, other system, bad value, ...: still packets a reader can decode), but not "
        "the receive rejects that are no packet (garbage, truncated, bad_crc: a tlog cannot mark them "
        "and a reader would lose the next packet over them). A log without CAN frames (for "
        "asc/blf/log) or MAVLink packets (for tlog) is an error, exit 2: nothing is written.",
    )
    ex.add_argument("log", metavar="LOG.mcap")
    ex.add_argument("--format", required=True, choices=("csv", "asc", "blf", "log", "tlog"))
    ex.add_argument("-o", "--out", metavar="FILE", help="output file (default: next to the log)")
    ex.set_defaults(func=_export)
    return parser


def _one_line_warnings(quiet: bool) -> None:
    """hil's own warnings (a signing key file others can read, ...) as one ``hil: warning:``
    line, not Python's two-line dump; none in a ``hil run`` plant child (its parent said it)."""
    import warnings

    show = warnings.showwarning

    def one_line(message, category, filename, lineno, file=None, line=None):
        if not category.__module__.startswith("hil."):
            return show(message, category, filename, lineno, file, line)
        if not quiet:
            print(f"hil: warning: {message}", file=sys.stderr)

    warnings.showwarning = one_line


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _one_line_warnings(quiet=getattr(args, "parent_pid", None) is not None)
    try:
        return args.func(args)
    except BusDown as exc:  # hil plant: its bus stayed down (hil run/control say it in _finish)
        print(f"hil: error: {exc}", file=sys.stderr)
        return BUS_DOWN
    except (UserError, ParamError, ModelError) as exc:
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
