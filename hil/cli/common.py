"""What the commands share: argument groups, checks made before any work, the run's log and
its ending. Every user mistake is one line (``UserError``), told before anything runs."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

from firmware_model import ModelError
from hil.errors import UserError
from hil.exitcodes import (
    ALL_SKIPPED,
    BUS_DOWN,
    FAILED,
    INTERRUPTED,
    USAGE,
    all_skipped_notice,
    criteria_exit_code,
    no_criteria_notice,
)
from hil.links.can.busopts import add_bus_arguments


class Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one ``hil: error:`` line like every other mistake."""

    def error(self, message: str) -> NoReturn:
        self.exit(USAGE, f"hil: error: {message} (see '{self.prog} --help')\n")


def writable_file(option: str, path: Path, inputs: Sequence[str | Path] = ()) -> None:
    """Refuse, before any work is done, an output file that cannot be written or that is
    one of the command's ``inputs`` (writing it would destroy what is being read).

    A missing parent directory is created (as for logs and figures); the file itself is
    probed by opening it for appending, and removed again if the probe created it.
    """
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory, not a file")
    if path.exists() and any(Path(i).exists() and path.samefile(i) for i in inputs):
        raise UserError(f"{option} {path}: is an input of this command; writing it would destroy it")
    ensure_directory(option, path.parent, named=path)
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot write: {exc.strerror or exc}") from None
    if not existed:
        path.unlink()


def ensure_directory(option: str, path: Path, named: Path | None = None) -> None:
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


def said(code: int) -> int:
    """``code``, with a line on stderr when it is the all-skipped one (which looks like a pass)."""
    if code == ALL_SKIPPED:
        print(all_skipped_notice(), file=sys.stderr)
    return code


@contextmanager
def writing(what: str) -> Iterator[None]:
    """An output that fails while it is written (disk full, ...) is one line too."""
    try:
        yield
    except OSError as exc:
        raise UserError(f"{what}: cannot write: {exc.strerror or exc}") from None


@contextmanager
def naming_file(sc) -> Iterator[None]:
    """Prefix the scenario file to an error of its [plant] model (the node does not know it)."""
    from hil.sim.plant import PlantModelError

    try:
        yield
    except (ModelError, PlantModelError) as exc:
        raise UserError(f"{sc.path}: [plant]: {exc}") from exc


def plot_format(path: str) -> None:
    """Refuse a figure format matplotlib cannot write, before the run rather than after it."""
    from matplotlib.backend_bases import FigureCanvasBase

    supported = sorted(FigureCanvasBase.get_supported_filetypes())
    ext = Path(path).suffix[1:]
    if ext.lower() not in supported:
        problem = f"unsupported format '{ext}'" if ext else "no file extension"
        raise UserError(f"--plot {path}: {problem}; supported: {', '.join(supported)}")


def bus_spec(args: argparse.Namespace):
    from hil.links.open import link_spec_from_args

    spec = link_spec_from_args(args)
    if spec.notice and getattr(args, "parent_pid", None) is None:  # a plant child: its parent said it
        print(spec.notice, file=sys.stderr)
    return spec


def checked_duration(args: argparse.Namespace) -> float | None:
    d = args.duration
    if d is not None and not (math.isfinite(d) and d > 0):
        raise UserError(f"--duration must be > 0 s and finite, got {d:g}")
    return d


def check_duration(args: argparse.Namespace, sc) -> None:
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


def checked_cpu(args: argparse.Namespace, check_allowed: bool = True) -> int | None:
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


def bus_scenario(args: argparse.Namespace):
    """The scenario of a bus command; --duration and --cpu are checked first, and after loading."""
    from hil.scenario.config import load_scenario

    checked_duration(args)
    # The plant child of `hil run` is pinned to the CPU after the loop's, wrapping around
    # os.cpu_count(); whether it may use it is warned about there, as before.
    checked_cpu(args, check_allowed=getattr(args, "parent_pid", None) is None)
    sc = load_scenario(args.config)
    check_duration(args, sc)
    if getattr(args, "lockstep", False) and not is_mavlink(args):  # CAN lockstep needs acks in the layout
        sc.hil.check_lockstep(sc.path)
    return sc


def is_mavlink(args: argparse.Namespace) -> bool:
    return getattr(args, "bus", "").partition(":")[0] == "mavlink"


def with_plant_clock(sc, ppm: float | None):
    """The scenario with the emulator's clock error from the command line, if given."""
    if ppm is None:
        return sc
    if not abs(ppm) <= 10_000:
        raise UserError(f"clock error {ppm!r} ppm: expected a number from -10000 to 10000")
    from dataclasses import replace

    return replace(sc, hil=replace(sc.hil, plant_clock_ppm=ppm))


def add_clock_arg(p: argparse.ArgumentParser, flag: str) -> None:
    p.add_argument(
        flag,
        type=float,
        metavar="PPM",
        help="real time: the plant emulator's clock runs this many ppm fast (+) or slow (-), as "
        "real hardware with its own crystal does ([hil] plant_clock_ppm; default 0)",
    )


def open_log(args: argparse.Namespace, sc, kind: str, offload: bool = False, **extra):
    from hil.log.sets import parse_log_split

    split = parse_log_split(args.log_split) if args.log_split is not None else None
    if args.no_log:
        if split is not None:
            raise UserError("--log-split splits the log: it cannot go with --no-log")
        return None
    from hil.log.runlog import default_log_path, open_run_log

    path = Path(args.log) if args.log else default_log_path(sc, kind)
    writable_file("--log", path, [args.config])
    run_kind = "lockstep" if getattr(args, "lockstep", False) else "realtime"
    return open_run_log(sc, path, split, run_kind=run_kind, offload=offload, **extra)


def logged(rec, sc, work, total: int | None = None, live=None, plant: bool = False):
    """Run ``work(hooks)``; always close the log, with the summary or the error.

    An error of the scenario's model names its file; a user error also names the log, on
    its one line. With ``total`` cycles known, a progress bar follows the run on a terminal
    (unless ``live``, a ``hil.live.session.LiveSession``, draws its status line there).
    ``plant``: a plant's run (``hil plant``), whose log takes its steps.
    """
    from hil.log.runlog import logged_run
    from hil.progress import ProgressBar

    on_cycle = None
    if total and sys.stderr.isatty() and (live is None or live.status is None):
        bar = ProgressBar("cycles")

        def on_cycle(record):
            bar(record["cycle"] + 1, total)

    if live is not None:
        inner = work

        def work(hooks):
            return inner(live.wrap(hooks))

        live.start()
    try:
        with naming_file(sc):
            return logged_run(rec, work, on_cycle, plant)
    except BaseException:
        if live is not None:
            live.close()
        raise


def add_live_arg(p: argparse.ArgumentParser) -> None:
    from hil.live import DEFAULT

    p.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT,
        metavar="[HOST:]PORT",
        help=f"serve the run to Foxglove or Lichtblick as it goes (WebSocket, the log's channels; "
        f"default {DEFAULT}: loopback unless a host is given; read-only)",
    )


def start_live(args: argparse.Namespace, mavlink: bool = False, plant: bool = False):
    """The ``--live`` server, started before anything runs (a port in use is one line), or None.

    ``plant``: a plant's run (``hil plant``), which also serves its steps."""
    if getattr(args, "live", None) is None:
        return None
    from hil.live.server import LiveServer, parse_address, topics_for

    address = parse_address(args.live)
    # --realtime --cpu N pins the loop to N: the server's threads keep off that CPU.
    loop_cpu = args.cpu if getattr(args, "realtime", False) else None
    server = LiveServer(address, topics_for(mavlink, plant), loop_cpu=loop_cpu)
    server.start()
    if not address.loopback:
        print(
            f"hil: warning: --live {address}: serving beyond this machine (not loopback); "
            "anyone who can reach it sees the run",
            file=sys.stderr,
        )
    return server


def live_session(args: argparse.Namespace, sc, rec, server, node: str = "controller", total=None):
    """The run's ``LiveSession`` (server, health, status line), or None when there is nothing to do."""
    from hil.live.status import StatusLine

    lockstep = getattr(args, "lockstep", False)
    status = StatusLine() if not lockstep else None
    if server is None and (status is None or not status.enabled):
        return None  # nothing to serve or draw (CI, a pipe): the session's modules stay unloaded
    from hil.live.session import LiveSession

    session = LiveSession(
        server, node, time_base="run" if lockstep else "wall", ts=sc.ts, recorder=rec, status=status, total=total
    )
    return session if session.active else None


def finish_run(sc, outcome, rec, allow_skip: bool, bus: object, live=None, judge=None) -> int:
    """Judge, print and log the end of a run; its exit code. ``judge``: (evaluate, summarize)
    of the run's side (default the controller's, ``hil.nodes.runner``; ``hil plant`` gives the
    plant's); an outcome's ``failures`` (reasons a run failed whatever its criteria: no samples,
    no controller, ...) are errors. Else the judged criteria decide (``criteria_exit_code``):
    the summary's verdict is no exit code, as a run that judged nothing did not pass but exits 3
    (0 with ``allow_skip``, or without criteria)."""
    from hil.log.runlog import close_run_log

    if judge is None:
        from hil.nodes.runner import evaluate_run, summarize

        judge = (evaluate_run, summarize)
    evaluate, summarize = judge
    results = evaluate(sc, outcome)
    text, _passed, data = summarize(sc, outcome, results)
    if live is not None:  # its last health and the summary go out (and the status line ends) first
        live.finish(data)
    print(text)
    if rec is not None:
        close_run_log(rec, data)
        print(f"log: {rec.describe()}")
    if outcome.interrupted:
        return INTERRUPTED
    if outcome.bus_down:
        print(f"hil: error: bus '{bus}' {outcome.bus_down}", file=sys.stderr)
        return BUS_DOWN
    for why in outcome.failures:
        print(f"hil: error: {why}", file=sys.stderr)
        return FAILED
    if not results:
        print(no_criteria_notice(sc.path, sc.controller), file=sys.stderr)
    return said(criteria_exit_code(results, allow_skip))


#: Every CONFIG argument: a file, or a built-in scenario by name (``hil.scenario.config.scenario_file``).
CONFIG_HELP = "scenario TOML file, or the name of a built-in scenario (hil scenarios)"


def add_bus_args(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("config", help=CONFIG_HELP)
    add_bus_arguments(p, default)
    p.add_argument(
        "--lockstep",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="plant waits for the command answering each state (deterministic, for CI); "
        "--no-lockstep: real time (the default, but for hil run --firmware pil)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="run length in s (default: the scenario's)")


def load_log(path: str, topics=None):
    """A log read back; a plant's log (``hil plant``) has its steps as its cycles
    (``hil.log.reader.plant_cycles``), ``contents.metadata["node"] == "plant"``."""
    from hil.log.reader import plant_cycles, read_log
    from hil.log.recorder import TOPIC_CYCLE, TOPIC_PLANT_STEP

    if topics is not None and TOPIC_CYCLE in topics:
        topics = {*topics, TOPIC_PLANT_STEP}
    contents = read_log(path, topics)
    if contents.warning:
        print(f"hil: warning: {contents.warning}", file=sys.stderr)
    if not contents.cycles and contents.plant_steps:
        contents.cycles = plant_cycles(contents.plant_steps)
    return contents


def log_sets(args: Sequence[str]):
    """The runs named (files, directories, globs, a split log's base name), each a ``LogSet``."""
    from hil.log.reader import read_metadata
    from hil.log.sets import Segment, expand, group

    return group([Segment.of(p, read_metadata(p)) for p in expand(args)])


def add_log_args(p: argparse.ArgumentParser) -> None:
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


def add_allow_skip(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--allow-skip",
        action="store_true",
        help="exit 0, not 3, when every criterion was skipped (e.g. a --duration shorter than their windows)",
    )


def add_rt_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--realtime", action="store_true", help="ask for SCHED_FIFO, mlockall (warns where not permitted)"
    )
    p.add_argument(
        "--cpu",
        type=int,
        metavar="N",
        help="with --realtime: pin the loop to CPU N (hil run pins the plant emulator to N+1; "
        "--live's server threads keep off N)",
    )
