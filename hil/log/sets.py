"""A run's log split over several files: the ``--log-split`` rule, the files' names, and
gathering a set back in order (``hil replay`` and ``hil report``).

A split log is ``<base>-0001.mcap``, ``<base>-0002.mcap``, ...; each file is a whole MCAP
log of its own (config and DBC attached, the run's metadata, its own summary). Its ``hil``
metadata adds ``run_id`` (the same in every file of the run), ``segment`` (1, 2, ...) and
``after_cycle`` (the number of the last cycle of the file before; -1 in the first), so a
reader can tell a missing file or a lost tail from a complete set.
"""

from __future__ import annotations

import glob
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import UserError

RUN_ID = "run_id"
SEGMENT = "segment"
AFTER_CYCLE = "after_cycle"
_UNITS_S = {"s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0}
_UNITS_B = {"b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "kib": 2**10, "mib": 2**20, "gib": 2**30}
_SPLIT_RE = re.compile(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([A-Za-z]+)\s*")


@dataclass(frozen=True)
class LogSplit:
    """When the recorder starts the next file: every ``seconds`` of run, or at ``size`` bytes."""

    text: str
    seconds: float | None = None
    size: int | None = None

    def cycles(self, ts: float) -> int | None:
        """The duration as a number of cycles of period ``ts`` (files then cut on cycle numbers)."""
        return None if self.seconds is None else max(1, round(self.seconds / ts))


def parse_log_split(text: str) -> LogSplit:
    """``30s``, ``15m``, ``1h``, ``2d`` or ``100MB``, ``512kB``, ``1GiB``; ``UserError`` otherwise."""
    m = _SPLIT_RE.fullmatch(text)
    unit = m.group(2).lower() if m else ""
    value = float(m.group(1)) if m else 0.0
    if m and value > 0 and unit in _UNITS_S:
        return LogSplit(text, seconds=value * _UNITS_S[unit])
    if m and value > 0 and unit in _UNITS_B and value * _UNITS_B[unit] >= 1:
        return LogSplit(text, size=round(value * _UNITS_B[unit]))
    raise UserError(f"--log-split '{text}': expected a duration like 30s, 15m, 1h or a size like 100MB")


def segment_path(base: Path, index: int) -> Path:
    """``runs/x.mcap`` -> ``runs/x-0001.mcap`` for segment 1."""
    return base.with_name(f"{base.stem}-{index:04d}{base.suffix or '.mcap'}")


def describe_files(paths: Sequence[Path]) -> str:
    """``a.mcap``, or ``a-0001.mcap .. a-0004.mcap (4 files)``."""
    if len(paths) == 1:
        return str(paths[0])
    return f"{paths[0]} .. {paths[-1]} ({len(paths)} files)"


def expand(args: Iterable[str]) -> list[Path]:
    """Log files as named: a directory gives its ``*.mcap``, a glob its matches (sorted), and a
    ``base.mcap`` that does not exist the set ``base-NNNN.mcap`` when there is one."""
    out: list[Path] = []
    for arg in args:
        p = Path(arg)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise UserError(f"{p}: no *.mcap log files in this directory")
            out += found
        elif glob.has_magic(arg) and not p.exists():
            found = sorted(Path(f) for f in glob.glob(arg))
            if not found:
                raise UserError(f"{arg}: no log file matches")
            out += found
        elif not p.exists() and segment_path(p, 1).exists():
            out += sorted(p.parent.glob(f"{glob.escape(p.stem)}-[0-9][0-9][0-9][0-9]{p.suffix or '.mcap'}"))
        else:
            out.append(p)  # a missing file is refused by the reader, naming it
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class Segment:
    path: Path
    run_id: str | None
    index: int | None
    after_cycle: int | None

    @classmethod
    def of(cls, path: Path, metadata: Mapping[str, str]) -> Segment:
        def number(key: str) -> int | None:
            try:
                return int(metadata[key])
            except (KeyError, ValueError):
                return None

        return cls(path, metadata.get(RUN_ID) or None, number(SEGMENT), number(AFTER_CYCLE))


@dataclass(frozen=True)
class LogSet:
    """The files of one run, in order, and what is missing from the set."""

    segments: tuple[Segment, ...]

    @property
    def paths(self) -> list[Path]:
        return [s.path for s in self.segments]

    @property
    def label(self) -> str:
        first = self.segments[0].path
        if len(self.segments) == 1:
            return first.stem
        return re.sub(r"-\d{4}$", "", first.stem)

    def missing(self) -> list[str]:
        """Segments absent from the set (by their numbers), one line each."""
        if len(self.segments) == 1 and self.segments[0].index in (None, 1):
            return []
        indices = [s.index for s in self.segments]
        if any(i is None for i in indices):
            return []
        have = set(indices)  # type: ignore[arg-type]
        lacking = [i for i in range(1, max(have) + 1) if i not in have]  # type: ignore[type-var]
        return [f"segment {i} of run {self.segments[0].run_id} is missing" for i in lacking]


def group(segments: Sequence[Segment]) -> list[LogSet]:
    """Segments of the same run (``run_id``) become one set, in segment order; the rest one set each.

    Sets come in the order their first file was named.
    """
    runs: dict[str, list[Segment]] = {}
    order: list[str | Segment] = []
    for s in segments:
        if s.run_id is None or s.index is None:
            order.append(s)
            continue
        if s.run_id not in runs:
            runs[s.run_id] = []
            order.append(s.run_id)
        runs[s.run_id].append(s)
    out = []
    for item in order:
        if isinstance(item, Segment):
            out.append(LogSet((item,)))
        else:
            out.append(LogSet(tuple(sorted(runs[item], key=lambda s: s.index or 0))))
    return out


def gap(previous_last_cycle: int | None, segment: Segment, previous: Path) -> str | None:
    """Why the cycles of ``segment`` do not follow on from those of the file before, or None."""
    if segment.after_cycle is None or previous_last_cycle is None:
        return None
    if segment.after_cycle == previous_last_cycle:
        return None
    if segment.after_cycle > previous_last_cycle:
        return (
            f"gap: cycles {previous_last_cycle + 1}..{segment.after_cycle} are missing between "
            f"{previous} and {segment.path} (the earlier file is unfinished?)"
        )
    return f"{segment.path} starts after cycle {segment.after_cycle}, before the end of {previous}"


def read_in_order(
    logset: LogSet, read: Callable[[Path], Any], problems: list[str]
) -> Iterator[tuple[Segment, Any, str | None]]:
    """Read the files of ``logset`` one after the other: ``(segment, contents, gap)``.

    ``read`` is ``hil.log.reader.read_log`` or a wrapper (``contents`` has ``cycles`` and
    ``summary``); ``gap`` says why this file's cycles do not follow on from the previous
    file's. Every problem (missing segments, gaps, a set that stops before the run's last
    file) is appended to ``problems`` as it is found; only one file is held at a time.
    """
    problems += logset.missing()
    last_cycle: int | None = None
    contents = None
    for i, seg in enumerate(logset.segments):
        contents = read(seg.path)
        why = gap(last_cycle, seg, logset.segments[i - 1].path) if i > 0 else None
        if why:
            problems.append(why)
        if contents.cycles:
            last_cycle = contents.cycles[-1]["cycle"]
        yield seg, contents, why
    segment = ((contents.summary if contents is not None else None) or {}).get("log_segment") or {}
    if segment.get("last") is False:
        problems.append(
            f"the set ends with segment {segment.get('index')}, not the run's last: later files are missing"
        )
