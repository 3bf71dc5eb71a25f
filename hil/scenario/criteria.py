"""Per-phase error figures and pass criteria, from a run's window figures (``hil.log.windows``)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.log.windows import WholeRun, Window, WindowSource
from hil.scenario.config import COUNT_METRICS, RUN_METRICS, Criterion
from hil.trace import Trace

if TYPE_CHECKING:  # at run time this module stays clear of the bus machinery
    from hil.nodes.controller import ControllerStats
    from hil.scenario.config import Scenario

SKIP_BEYOND_RUN = "window beyond the end of the run"
SKIP_NO_BUS = "no bus in a simulation"
SKIP_NO_FAULT_TRUTH = "no fault values: the frame layout has no FaultTruth (see [hil.dbc] fault)"
SKIP_NO_ESTIMATE = "no fault estimate: the controller sent no ControllerStatus frame in this window"
_FAULT_METRICS = ("max_abs_fault_error", "rms_fault_error")


NOT_REJECTED = ("accepted", "lost", "sync")
"""Decoder counts that are not refusals: ``sync`` frames are a new sequence's first frames,
held back until it is confirmed (every run starts with one), not faulty ones."""


def rejected_by_reason(stats: Mapping[str, int]) -> dict[str, int]:
    """The decoder's reject counts: every count but those of ``NOT_REJECTED``.

    Taken by exclusion so that reject reasons the decoder gains later count unchanged.
    """
    return {k: v for k, v in stats.items() if k not in NOT_REJECTED}


def rejected_count(stats: Mapping[str, int]) -> int:
    """Frames the decoder refused, for any reason (the ``rejected_frames`` metric)."""
    return sum(rejected_by_reason(stats).values())


@dataclass(frozen=True)
class RunFigures:
    """What a HIL run counted besides its windows: the count metrics and the run's extent."""

    end: float  # s of plant time the run covered (overrun cycles included)
    overruns: int
    safe_cycles: int
    lost_frames: int
    rejected_frames: int

    @classmethod
    def of(cls, stats: ControllerStats, decoder_stats: Mapping[str, int], ts: float) -> RunFigures:
        return cls(
            end=(stats.cycles + stats.overruns) * ts,
            overruns=stats.overruns,
            safe_cycles=stats.safe_cycles,
            lost_frames=decoder_stats.get("lost", 0),
            rejected_frames=rejected_count(decoder_stats),
        )


def _source(run: WindowSource | Trace) -> WindowSource:
    return WholeRun(run) if isinstance(run, Trace) else run


def judged_windows(scenario: Scenario, controller: str) -> tuple[list[Window], list[Window]]:
    """The windows a run of ``controller`` is judged on: fault phases and criteria windows,
    and those of them that need a lateness histogram (``wake_lateness_p99``)."""
    criteria = scenario.criteria_for(controller)
    windows = [*scenario.fault.phases(scenario.duration), *((c.start, c.end) for c in criteria)]
    lateness = [(c.start, c.end) for c in criteria if c.metric == "wake_lateness_p99"]
    return windows, lateness


def metric(run: WindowSource | Trace, name: str, start: float | None, end: float | None) -> float:
    """The value of ``name`` (see ``hil.scenario.config.METRICS``) over ``[start, end)``."""
    return _source(run).window(start, end).value(name)


@dataclass(frozen=True)
class PhaseRow:
    start: float
    end: float
    max_abs_y: float
    rms_y: float
    rms_fault_error: float
    total_variation_u: float


PHASE_METRICS = ("max_abs_y", "rms_y", "rms_fault_error", "total_variation_u")  # PhaseRow's figures


def clip_phases(phases: Iterable[tuple[float, float]], end: float) -> list[tuple[float, float]]:
    """The phases of a run that ended at ``end`` (s): those that begin before it, the last cut there."""
    return [(a, min(b, end)) for a, b in phases if a < end - 1e-9]


def phase_table(
    run: WindowSource | Trace, phases: Iterable[tuple[float, float]], end: float | None = None
) -> list[PhaseRow]:
    """A row of figures per fault phase; ``end`` (s): where the run ended, as the criteria's
    ``SKIP_BEYOND_RUN`` takes it: a phase that begins there or later has no row (it had no
    sample: a row of NaN), one the run ends inside is cut there (``10-15``, not ``10-20``)."""
    source = _source(run)
    rows = []
    for a, b in phases:  # the figures of the phase as registered (a run's windows are), its end cut
        if end is not None and a >= end - 1e-9:
            continue
        w = source.window(a, b)
        rows.append(PhaseRow(a, b if end is None else min(b, end), *(w.value(m) for m in PHASE_METRICS)))
    return rows


def format_phase_table(rows: Sequence[PhaseRow], title: str = "") -> str:
    head = f"{'phase [s]':>14}  {'max|y|':>10}  {'RMS y':>10}  {'RMS f_est err':>13}  {'TV(u)':>10}"
    lines = [title] if title else []
    lines += [head, "-" * len(head)]
    for r in rows:
        span = f"{r.start:g}-{r.end:g}"
        lines.append(
            f"{span:>14}  {r.max_abs_y:10.5f}  {r.rms_y:10.5f}  {r.rms_fault_error:13.5f}  "
            f"{r.total_variation_u:10.2f}"
        )
    return "\n".join(lines)


@dataclass(frozen=True)
class CriterionResult:
    """One criterion checked against a run: judged (PASS or FAIL on ``value``) or not (SKIP).

    ``passed`` is True only for a judged criterion that held: one the run could not judge (a
    window beyond its end, a bus metric in a simulation) is neither passed nor failed.
    """

    criterion: Criterion
    value: float
    passed: bool
    skipped: bool = False
    reason: str = ""  # why it was not judged

    @property
    def judged(self) -> bool:
        return not self.skipped

    @property
    def failed(self) -> bool:
        return self.judged and not self.passed

    @property
    def status(self) -> str:
        return "SKIP" if self.skipped else "PASS" if self.passed else "FAIL"

    @property
    def measured(self) -> str:
        return "" if self.skipped else f"{self.value:.5g}"

    def message(self) -> str:
        """``measured 0.012, limit <= 0.05``, or the reason of a skip."""
        if self.skipped:
            return self.reason
        return f"measured {self.measured}, limit {self.criterion.limit()}"

    def as_dict(self) -> dict[str, Any]:
        c = self.criterion
        return {
            "criterion": c.describe(),
            "metric": c.metric,
            "value": self.value,
            "max": c.max,
            "min": c.min,
            "passed": self.passed,
            "judged": self.judged,
            "skipped": self.skipped,
            "reason": self.reason,
        }


STATUSES = ("PASS", "FAIL", "SKIP")


def status_of(row: Mapping[str, Any]) -> str:
    """The status of a result as data (``CriterionResult.as_dict``, a log's summary).

    ``skipped`` decides first: logs written before a skip stopped counting as passed have
    ``passed`` true on their skipped criteria."""
    return "SKIP" if row.get("skipped") else "PASS" if row.get("passed") else "FAIL"


@dataclass(frozen=True)
class CriteriaCounts:
    """How many of a run's criteria were judged, passed, failed and not judged.

    The one place these are counted and said: ``line()`` is what every summary prints
    (``hil sim``, ``run``, ``plant``, ``test``, ``replay --closed-loop``, ``hil.api.Run``)
    and ``as_dict()`` what the logs' summaries and metrics.json carry.
    """

    total: int
    passed: int
    failed: int

    @classmethod
    def of_statuses(cls, statuses: Iterable[str]) -> CriteriaCounts:
        seen = list(statuses)
        unknown = set(seen) - set(STATUSES)
        if unknown:
            raise ValueError(f"unknown criterion status {sorted(unknown)}; expected one of {STATUSES}")
        return cls(len(seen), seen.count("PASS"), seen.count("FAIL"))

    @classmethod
    def of(cls, results: Iterable[CriterionResult]) -> CriteriaCounts:
        return cls.of_statuses(r.status for r in results)

    @property
    def judged(self) -> int:
        return self.passed + self.failed

    @property
    def not_judged(self) -> int:
        return self.total - self.judged

    @property
    def passes(self) -> bool:
        """The criteria's verdict: at least one judged, and every judged one held.

        A run that judged nothing has not passed, whatever its exit code (3, or 0 with
        ``--allow-skip`` or without criteria: ``hil.exitcodes.criteria_exit_code``)."""
        return self.judged > 0 and self.failed == 0

    def line(self) -> str:
        """``6 criteria: 3 judged, 3 passed, 0 failed, 3 not judged``."""
        noun = "criterion" if self.total == 1 else "criteria"
        return (
            f"{self.total} {noun}: {self.judged} judged, {self.passed} passed, {self.failed} failed, "
            f"{self.not_judged} not judged"
        )

    def as_dict(self) -> dict[str, int]:
        return {
            "total": self.total,
            "judged": self.judged,
            "passed": self.passed,
            "failed": self.failed,
            "not_judged": self.not_judged,
        }


def _skip_reason(c: Criterion, run: RunFigures | None, end: float | None) -> str:
    if run is None and c.metric in RUN_METRICS:
        return SKIP_NO_BUS
    end = run.end if run is not None else end
    if end is None:
        return ""
    beyond = (c.end is not None and c.end > end + 1e-9) or (c.start is not None and c.start >= end - 1e-9)
    return SKIP_BEYOND_RUN if beyond else ""


def _holds(c: Criterion, v: float) -> bool:
    # nan (an empty window) never holds
    return bool(np.isfinite(v)) and (c.max is None or v <= c.max) and (c.min is None or v >= c.min)


def evaluate(
    windows: WindowSource | Trace,
    criteria: Sequence[Criterion],
    run: RunFigures | None = None,
    *,
    end: float | None = None,
) -> list[CriterionResult]:
    """Check each criterion against the run's windows (a trace: any window) and counts.

    Without ``run`` (a simulation) run metrics are not judged. Criteria whose window the
    run did not cover (a shortened ``--duration`` or ``[run] duration``) are not judged
    either, the run's extent being ``run.end`` or, without ``run``, ``end`` (s of plant
    time: ``samples * ts``; None: unknown, every window judged).
    """
    source = _source(windows)
    out = []
    for c in criteria:
        reason = _skip_reason(c, run, end)
        if not reason and c.metric in _FAULT_METRICS:
            w = source.window(c.start, c.end)
            reason = SKIP_NO_FAULT_TRUTH if not w.knows_fault else "" if w.knows_estimate else SKIP_NO_ESTIMATE
        if reason:
            out.append(CriterionResult(c, float("nan"), False, skipped=True, reason=reason))
            continue
        whole_run = c.start is None and c.end is None
        if c.metric in COUNT_METRICS or (c.metric == "safe_cycles" and whole_run):
            assert run is not None  # _skip_reason skipped it otherwise
            v = float(getattr(run, c.metric))
        else:
            v = source.window(c.start, c.end).value(c.metric)
        out.append(CriterionResult(c, v, _holds(c, v)))
    return out


def evaluate_sim(scenario: Scenario, controller: str, trace: Trace) -> list[CriterionResult]:
    """The criteria of ``controller`` judged on a simulation of ``scenario``, as ``hil sim``
    judges them: bus metrics not judged (no bus), and windows beyond the simulated samples
    not judged, as a HIL run of the same length says (``SKIP_BEYOND_RUN``)."""
    return evaluate(trace, scenario.criteria_for(controller), end=len(trace) * scenario.ts)


def format_criteria(results: Sequence[CriterionResult]) -> str:
    """The criteria table of a summary: one line per criterion, then ``CriteriaCounts.line``."""
    width = max(len(r.criterion.subject()) for r in results) if results else 0
    lines = []
    for r in results:
        subject = r.criterion.subject()
        if r.skipped:
            lines.append(f"  SKIP  {subject:<{width}}  {r.criterion.limit()}: {r.reason}")
        else:
            lines.append(f"  {r.status}  {subject:<{width}}  {r.message()}")
    lines.append(CriteriaCounts.of(results).line())
    return "\n".join(lines)


def criteria_lines(results: Sequence[CriterionResult]) -> list[str]:
    """A summary's criteria: ``criteria:``, the table and its counts line; none without criteria
    (the commands say so in a notice instead)."""
    return ["criteria:", format_criteria(results)] if results else []


def sim_summary(scenario: Scenario, trace: Trace, results: Sequence[CriterionResult]) -> str:
    """What ``hil sim`` prints of one simulation: its phase table and its criteria."""
    rows = phase_table(trace, scenario.fault.phases(scenario.duration), end=len(trace) * scenario.ts)
    table = format_phase_table(rows, f"== {trace.label}")
    return "\n".join([table, *criteria_lines(results)])
