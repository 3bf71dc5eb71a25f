"""How a report writes a number, a verdict and a limit: the Markdown and the HTML page alike."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hil.scenario.criteria import CriteriaCounts

EVENTS_SHOWN = 50
"""Events listed per run in a report (the log keeps all of them)."""


def fmt(v: float | None, spec: str = ".5f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def verdict(passed: bool | None, counts: Mapping[str, int] | None = None) -> str:
    """A run's ``PASS``/``FAIL``, ``n/a`` when unknown; ``SKIP`` for a run that did not pass
    because it judged nothing (``counts``: metrics.json's ``criteria_counts``), not that failed."""
    if passed is None:
        return "n/a"
    if passed:
        return "PASS"
    return "SKIP" if counts is not None and counts["judged"] == 0 else "FAIL"


def counts_line(counts: Mapping[str, int]) -> str:
    """metrics.json's ``criteria_counts`` said as every summary says them."""
    return CriteriaCounts(counts["total"], counts["passed"], counts["failed"]).line()


def criterion_value(c: Mapping[str, Any]) -> str:
    v = c.get("value")
    return "" if c.get("skipped") or v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.5g}"


def limit_text(c: Mapping[str, Any]) -> str:
    parts = []
    if c.get("min") is not None:
        parts.append(f">= {c['min']:g}")
    if c.get("max") is not None:
        parts.append(f"<= {c['max']:g}")
    return ", ".join(parts)
