"""``hil replay``: a log explained by the whole chain from its raw frames (the default), by the firmware model from its cycle records (``--fast``), or a what-if (``--closed-loop``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hil.cli.common import load_log, log_sets, naming_file, said
from hil.errors import UserError
from hil.exitcodes import criteria_exit_code, no_criteria_notice


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="prove a log is explained by the node's own code: replay it byte for byte",
        description="Rebuild the controller from the log's attached config and replay its whole decision "
        "chain from the raw frames: the received frames through the node's own port (E2E, plausibility), "
        "supervisor and firmware, its sent frames compared byte for byte and its mode cycle by cycle. "
        "Prints 'N/N commands byte-identical, modes identical' (exit 0) or the first cycle whose frames or "
        "mode differ (exit 1). A log without frames (hil sim --log without --codec, a log from before frame "
        "replay) is replayed from its cycle records instead, with a one-line notice on stderr. --fast: the "
        "cycle-record replay only ('N/N cycles bit-identical', or the first divergent cycle with both "
        "values and its inputs).",
    )
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="MCAP log of hil run / control / sim --log (of hil run --firmware: the model replayed on the "
        "states the firmware received, its frames against the firmware's); or the files of a split log (--log-split), "
        "a directory or glob of them, or their base name: replayed in order as one run",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config value before replaying, e.g. controller.anneftcs.k=14 (repeatable); "
        "a key the scenario format does not know, or of a controller the run did not use, is refused "
        "(exit 2), and so are keys that change what the recorded inputs mean (run.ts, run.substeps, "
        "run.x0, run.duration, run.controller, plant.*, fault.*) unless --closed-loop",
    )
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="what-if: re-simulate plant and fault from the attached scenario with the --set changes "
        "(as hil sim) and print its criteria beside the recorded run's (from the log's summary, else "
        "computed from its cycle records); exit 0 when the what-if passes, 1 when a criterion fails, "
        "3 when every criterion was skipped. Without --set: the recorded scenario as is",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="the firmware model alone, from the cycle records' inputs and outputs ('N/N cycles "
        "bit-identical'): several times faster than the default whole-chain replay, and it proves less "
        "(it takes the node's word for decoding, counters and the supervisor's inputs)",
    )
    p.add_argument(
        "--frames",
        action="store_true",
        help="the whole-chain replay from the raw frames, which is the default: kept so that scripts "
        "written for it still work. With it a log without frames is an error (exit 2) instead of "
        "falling back to the cycle records",
    )
    p.set_defaults(func=command)


def _plant_log(logset) -> str | None:
    """A plant's log: the firmware it ran against ("sil", "pil"), else a ``UserError`` in one line
    (``hil plant``'s log holds no controller decision to replay); None: not a plant's log."""
    from hil.log.reader import read_metadata

    path = logset.segments[0].path
    meta = read_metadata(path)
    if meta.get("node") == "plant" and meta.get("firmware") in ("sil", "pil"):
        return meta["firmware"]
    if meta.get("node") == "plant":
        raise UserError(
            f"{path}: a plant's log (hil plant): it holds the plant's side only (states sent, commands "
            "received and applied), no controller decisions to replay; hil report and hil export read it"
        )
    return None


def _replay_firmware(args: argparse.Namespace, logset) -> int:
    """A firmware run's log: hil's controller node on the states the firmware received, its
    frames against the firmware's (``hil.diagnose.firmwarereplay``)."""
    from hil.diagnose.firmwarereplay import firmware_replay
    from hil.diagnose.replay import scenario_from_log
    from hil.log.recorder import TOPIC_FRAMES

    if args.set or args.closed_loop or getattr(args, "fast", False):
        raise UserError(
            "a firmware run's log is replayed as it is (the model against the firmware's frames): "
            "--set, --closed-loop and --fast do not apply"
        )
    if len(logset.segments) != 1:
        raise UserError("a firmware run's log is one file (hil run --firmware does not split logs)")
    path = logset.segments[0].path
    contents = load_log(str(path), {TOPIC_FRAMES})
    sc = scenario_from_log(contents.attachments, path, ())
    with naming_file(sc):
        result = firmware_replay(sc, contents.frames, contents.metadata)
    unfinished = "" if contents.complete else " (log unfinished: replayed the frames it holds)"
    print(f"{result.describe()}{unfinished}")
    return 0 if result.ok else 1


def command(args: argparse.Namespace) -> int:
    sets = log_sets(args.logs)
    if len(sets) != 1:
        raise UserError(f"hil replay takes one run; the logs given are {len(sets)} runs: replay each alone")
    [logset] = sets
    if _plant_log(logset) is not None:
        return _replay_firmware(args, logset)
    frames, fast = getattr(args, "frames", False), getattr(args, "fast", False)
    if fast and frames:
        raise UserError("--fast and --frames: choose one (--fast replays the cycle records, --frames the raw frames)")
    if args.closed_loop and (frames or fast):
        which = "--frames" if frames else "--fast"
        raise UserError(f"--closed-loop and {which}: choose one (a what-if re-simulates; {which} replays the log)")
    if args.closed_loop:
        return said(_what_if(logset, args.set or ()))
    notice = ""
    if not fast:
        code = _replay_frames(args, logset, fall_back=not frames)
        if not isinstance(code, str):
            return code
        notice = code
    return _replay_cycles(args, logset, notice)


def _replay_cycles(args: argparse.Namespace, logset, notice: str = "") -> int:
    """``hil replay --fast`` (and a log without frames): the firmware model from the cycle records.

    ``notice``: why the frames could not be replayed, said on stderr with the result (an
    error of the cycle-record replay is then the one line there is)."""
    from hil.diagnose.replay import NEEDS, NEEDS_WHEN_STEPPED, Replayer, scenario_from_log
    from hil.log.reader import check_cycles
    from hil.log.recorder import TOPIC_CYCLE, TOPIC_SUMMARY
    from hil.log.sets import read_in_order
    from hil.progress import ProgressBar

    n = len(logset.segments)
    problems: list[str] = []
    replayer = None
    unfinished = ""
    read = lambda path: load_log(str(path), {TOPIC_CYCLE, TOPIC_SUMMARY})  # noqa: E731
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
        with naming_file(replayer.scenario):
            fed = replayer.feed(contents.cycles, progress=ProgressBar(label))
        if not fed:
            break
    assert replayer is not None
    result = replayer.result
    if notice and result.cycles:
        print(notice, file=sys.stderr)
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


def _replay_frames(args: argparse.Namespace, logset, fall_back: bool) -> int | str:
    """``hil replay``: the node's whole decision chain from the recorded frames; the exit code.
    A log that cannot be replayed so: a one-line error, or with ``fall_back`` the notice to give
    with the cycle-record replay instead."""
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
    for _seg, contents, gap in read_in_order(logset, lambda path: load_log(str(path), topics), problems):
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
            progress=ProgressBar("replay"),
        )
    except FramesMissing as exc:
        if not fall_back:
            raise UserError(str(exc)) from None
        why = str(exc).replace(": replay without --frames", "")
        return f"hil: notice: {why}; replaying its cycle records instead (as --fast)"
    unfinished = "" if last.complete else " (log unfinished: replayed the cycles it holds)"
    files = "" if len(logset.segments) == 1 else f" in {len(logset.segments)} files"
    print(f"{result.describe()}{files}{unfinished}")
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
    read = lambda path: load_log(str(path), {TOPIC_CYCLE, TOPIC_SUMMARY})  # noqa: E731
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
