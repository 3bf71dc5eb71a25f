"""Per-phase error figures and pass criteria, computed from a trace."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.config import Criterion
from hil.trace import Trace


def window(trace: Trace, start: float, end: float) -> np.ndarray:
    """Boolean mask of the samples with ``start <= t < end`` (a tolerance absorbs k*Ts rounding)."""
    t = trace["t"]
    eps = 1e-9
    return (t >= start - eps) & (t < end - eps)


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
    skipped: bool = False  # the window lies beyond the end of the run


def evaluate(
    trace: Trace, criteria: Sequence[Criterion], run_end: float | None = None
) -> list[CriterionResult]:
    """Check each criterion; with ``run_end``, those whose window the run did not cover are skipped."""
    out = []
    for c in criteria:
        if run_end is not None and c.end > run_end + 1e-9:
            out.append(CriterionResult(c, float("nan"), True, skipped=True))
            continue
        v = metric(trace, c.metric, c.start, c.end)
        ok = bool(np.isfinite(v))
        if c.max is not None:
            ok = ok and v <= c.max
        if c.min is not None:
            ok = ok and v >= c.min
        out.append(CriterionResult(c, v, ok))
    return out


def format_criteria(results: Sequence[CriterionResult]) -> str:
    lines = []
    for r in results:
        if r.skipped:
            lines.append(f"  SKIP  {r.criterion.describe():<52} window beyond the end of the run")
            continue
        mark = "PASS" if r.passed else "FAIL"
        lines.append(f"  {mark}  {r.criterion.describe():<52} measured {r.value:.5g}")
    return "\n".join(lines)
