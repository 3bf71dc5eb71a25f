"""Per-phase error figures and pass criteria, computed from a trace and a run's figures."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.config import COUNT_METRICS, RUN_METRICS, Criterion
from hil.trace import Trace

if TYPE_CHECKING:  # at run time this module stays clear of the bus machinery
    from hil.controller_node import ControllerStats

SKIP_BEYOND_RUN = "window beyond the end of the run"
SKIP_NO_BUS = "no bus in a simulation"
SKIP_NO_FAULT_TRUTH = "no fault values: the frame layout has no FaultTruth (see [hil.dbc] fault)"
_FAULT_METRICS = ("max_abs_fault_error", "rms_fault_error")


def _mask(t: np.ndarray, start: float | None, end: float | None) -> np.ndarray:
    eps = 1e-9  # absorbs k*Ts rounding
    lo = -math.inf if start is None else start - eps
    hi = math.inf if end is None else end - eps
    return (t >= lo) & (t < hi)


def window(trace: Trace, start: float, end: float) -> np.ndarray:
    """Boolean mask of the samples with ``start <= t < end``."""
    return _mask(trace["t"], start, end)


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
    """What a HIL run measured besides the trace: the input of every run metric."""

    end: float  # s of plant time the run covered (overrun cycles included)
    overruns: int
    safe_cycles: int
    lost_frames: int
    rejected_frames: int
    cycles: Sequence[Mapping[str, Any]]  # the cycle records: t, mode, lateness, state_age

    @classmethod
    def of(
        cls,
        stats: ControllerStats,
        records: Sequence[Mapping[str, Any]],
        decoder_stats: Mapping[str, int],
        ts: float,
    ) -> RunFigures:
        return cls(
            end=(stats.cycles + stats.overruns) * ts,
            overruns=stats.overruns,
            safe_cycles=stats.safe_cycles,
            lost_frames=decoder_stats.get("lost", 0),
            rejected_frames=rejected_count(decoder_stats),
            cycles=records,
        )


def run_metric(run: RunFigures, name: str, start: float | None, end: float | None) -> float:
    """A run metric (``hil.config.RUN_METRICS``); the cycle ones over ``[start, end)`` when given."""
    if name in COUNT_METRICS or (name == "safe_cycles" and start is None and end is None):
        return float(getattr(run, name))
    t = np.array([r["t"] for r in run.cycles], dtype=float)
    picked = [r for r, inside in zip(run.cycles, _mask(t, start, end)) if inside]
    if name == "safe_cycles":
        return float(sum(r["mode"] == "SAFE" for r in picked))
    if name == "wake_lateness_p99":
        lateness = [r["lateness"] for r in picked]
        return float(np.percentile(lateness, 99)) if lateness else float("nan")
    if name == "max_state_age":
        ages = [r["state_age"] for r in picked if r["state_age"] is not None]
        return float(max(ages)) if ages else float("nan")
    raise ValueError(f"unknown run metric {name!r}")


def metric(trace: Trace, name: str, start: float, end: float) -> float:
    """The value of ``name`` (see ``hil.config.METRICS``) over ``[start, end)``."""
    m = window(trace, start, end)
    if not m.any():
        return float("nan")
    y = trace["x1"][m]
    if name == "max_abs_y":
        return float(np.max(np.abs(y)))
    if name == "rms_y":
        return float(np.sqrt(np.mean(y * y)))
    if name == "max_abs_x2":
        return float(np.max(np.abs(trace["x2"][m])))
    err = trace["fault_estimate"][m] - trace["f"][m]
    if name == "max_abs_fault_error":
        return float(np.max(np.abs(err)))
    if name == "rms_fault_error":
        return float(np.sqrt(np.mean(err * err)))
    if name == "total_variation_u":
        return float(np.sum(np.abs(np.diff(trace["u"][m]))))
    raise ValueError(f"unknown metric {name!r}")


@dataclass(frozen=True)
class PhaseRow:
    start: float
    end: float
    max_abs_y: float
    rms_y: float
    rms_fault_error: float
    total_variation_u: float


def phase_table(trace: Trace, phases: Sequence[tuple[float, float]]) -> list[PhaseRow]:
    return [
        PhaseRow(
            a,
            b,
            metric(trace, "max_abs_y", a, b),
            metric(trace, "rms_y", a, b),
            metric(trace, "rms_fault_error", a, b),
            metric(trace, "total_variation_u", a, b),
        )
        for a, b in phases
    ]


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
    criterion: Criterion
    value: float
    passed: bool
    skipped: bool = False
    reason: str = ""  # why it was skipped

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
            "skipped": self.skipped,
            "reason": self.reason,
        }


def _skip_reason(c: Criterion, run: RunFigures | None) -> str:
    if run is None:
        return SKIP_NO_BUS if c.metric in RUN_METRICS else ""
    beyond = (c.end is not None and c.end > run.end + 1e-9) or (
        c.start is not None and c.start >= run.end - 1e-9
    )
    return SKIP_BEYOND_RUN if beyond else ""


def _has_fault(trace: Trace, c: Criterion) -> bool:
    """Whether the trace knows f in the criterion's window (a user DBC may carry no FaultTruth)."""
    m = window(trace, c.start, c.end)  # type: ignore[arg-type]  # trace metrics have both
    return bool(np.isfinite(trace["f"][m]).any()) or not m.any()


def _holds(c: Criterion, v: float) -> bool:
    # nan (an empty window) never holds
    return bool(np.isfinite(v)) and (c.max is None or v <= c.max) and (c.min is None or v >= c.min)


def evaluate(
    trace: Trace, criteria: Sequence[Criterion], run: RunFigures | None = None
) -> list[CriterionResult]:
    """Check each criterion against the trace and, for run metrics, the run's figures.

    Without ``run`` (a simulation) run metrics are skipped; with it, criteria whose window
    the run did not cover (a shortened ``--duration``) are skipped.
    """
    out = []
    for c in criteria:
        reason = _skip_reason(c, run)
        if not reason and c.metric in _FAULT_METRICS and not _has_fault(trace, c):
            reason = SKIP_NO_FAULT_TRUTH
        if reason:
            out.append(CriterionResult(c, float("nan"), True, skipped=True, reason=reason))
            continue
        if c.metric in RUN_METRICS:
            assert run is not None  # _skip_reason skipped it otherwise
            v = run_metric(run, c.metric, c.start, c.end)
        else:
            v = metric(trace, c.metric, c.start, c.end)  # type: ignore[arg-type]  # mandatory here
        out.append(CriterionResult(c, v, _holds(c, v)))
    return out


def format_criteria(results: Sequence[CriterionResult]) -> str:
    width = max(len(r.criterion.subject()) for r in results) if results else 0
    lines = []
    for r in results:
        subject = r.criterion.subject()
        if r.skipped:
            lines.append(f"  SKIP  {subject:<{width}}  {r.criterion.limit()}: {r.reason}")
        else:
            lines.append(f"  {r.status}  {subject:<{width}}  {r.message()}")
    return "\n".join(lines)
