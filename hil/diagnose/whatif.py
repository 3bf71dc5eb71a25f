"""Closed-loop what-if replay: would the recorded run's criteria still hold with changed parameters?

A cycle-record replay (``hil.diagnose.replay``) feeds the controller the recorded states, so with a
changed gain it can only say *where* the outputs first differ: the plant never answers the
new commands. To judge the criteria, the loop has to be closed again: the plant and the
fault are re-simulated from the log's attached scenario with the ``--set`` changes
(``hil.sim.simulate.simulate``, no bus, as ``hil sim``), the scenario's criteria are evaluated
on that trace, and each is printed beside the recorded run's figure for it: those of the
log's ``/hil/summary`` (``hil run``/``control`` record their criteria results there), or,
for a log without them (``hil sim --log``), computed from its cycle records.

Without overrides the what-if is the recorded scenario as is: a sanity check, its figures
are those of ``hil sim`` of the attached config.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.diagnose.replay import scenario_from_log
from hil.log.windows import WholeRun
from hil.scenario.config import Criterion, Scenario
from hil.scenario.criteria import CriteriaCounts, CriterionResult, evaluate, evaluate_sim, status_of
from hil.scenario.overrides import parse_assignment
from hil.sim.simulate import simulate

Subject = tuple[str, float | None, float | None]  # metric, start, end: what a criterion measures


def _subject(c: Criterion) -> Subject:
    return c.metric, c.start, c.end


@dataclass(frozen=True)
class RecordedFigure:
    """The recorded run's result of one criterion (from its summary or its cycle records)."""

    criterion: str  # as described when recorded, limit included
    limit: str
    value: float
    status: str  # PASS, FAIL or SKIP

    @classmethod
    def of(cls, r: CriterionResult) -> RecordedFigure:
        return cls(r.criterion.describe(), r.criterion.limit(), r.value, r.status)


@dataclass(frozen=True)
class WhatIfRow:
    """One line of the table: the what-if's result and the recorded figure of the same subject."""

    result: CriterionResult
    recorded: RecordedFigure | None  # None: the recorded run had no such criterion


@dataclass(frozen=True)
class WhatIf:
    """A closed-loop what-if: the changed scenario, its controller, and the criteria table."""

    scenario: Scenario
    controller: str
    overrides: tuple[str, ...]
    rows: tuple[WhatIfRow, ...]
    recorded_source: str  # where the recorded figures come from, for the table's heading

    @property
    def results(self) -> list[CriterionResult]:
        return [row.result for row in self.rows]


def _number(v: Any) -> float:
    return math.nan if v is None else float(v)


def _from_summary(summary: Mapping[str, Any], criteria: Sequence[Criterion]) -> dict[Subject, RecordedFigure]:
    """The summary's criteria results (``CriterionResult.as_dict``), matched to the recorded
    scenario's criteria by their description (subject and limit), which the summary keeps."""
    by_text = {d.get("criterion"): d for d in summary.get("criteria") or () if isinstance(d, Mapping)}
    out = {}
    for c in criteria:
        d = by_text.get(c.describe())
        if d is None:
            continue
        out[_subject(c)] = RecordedFigure(c.describe(), c.limit(), _number(d.get("value")), status_of(d))
    return out


def recorded_figures(
    recorded: Scenario,
    controller: str,
    summary: Mapping[str, Any] | None,
    cycles: Sequence[Mapping[str, Any]],
) -> tuple[dict[Subject, RecordedFigure], str]:
    """The recorded run's criteria results by subject, and where they were taken from.

    The summary's are the run's own verdict (run metrics included, judged with its counts);
    only a log without them has them computed here, from its cycle records (run metrics then
    skip, as in a simulation).
    """
    criteria = recorded.criteria_for(controller)
    if summary is not None and "criteria" in summary:
        return _from_summary(summary, criteria), "the log's summary"
    results = evaluate(WholeRun.of_records(cycles), criteria, end=len(cycles) * recorded.ts) if cycles else []
    figures = {_subject(r.criterion): RecordedFigure.of(r) for r in results}
    return figures, f"computed from the log's {len(cycles)} cycle records"


def what_if(
    attachments: Mapping[str, bytes],
    log_path: Path,
    overrides: Sequence[str],
    recorded_controller: str | None,
    summary: Mapping[str, Any] | None,
    cycles: Sequence[Mapping[str, Any]],
) -> WhatIf:
    """Re-simulate the log's scenario with ``overrides`` and judge it beside the recorded run.

    ``recorded_controller`` is the log's (its metadata; None: the config's ``[run]
    controller``); the what-if runs it too unless ``run.controller`` is overridden.
    """
    recorded = scenario_from_log(attachments, log_path)
    controller = recorded_controller or recorded.controller
    changed = scenario_from_log(
        attachments, log_path, overrides, controller=controller, closed_loop=True
    )
    if any(parse_assignment(o).key == "run.controller" for o in overrides):
        controller = changed.controller
    figures, source = recorded_figures(recorded, controller, summary, cycles)
    trace = simulate(changed, controller)
    results = evaluate_sim(changed, controller, trace)  # no run figures: bus metrics skip
    rows = tuple(WhatIfRow(r, figures.get(_subject(r.criterion))) for r in results)
    return WhatIf(changed, controller, tuple(overrides), rows, source)


def _cell(value: float, status: str) -> str:
    return status if status == "SKIP" else f"{value:.6g} {status}"


def format_what_if(w: WhatIf) -> str:
    """The criteria table: criterion, limit, recorded measured + status, what-if measured + status.

    A recorded figure judged against another limit (a ``criteria`` override) says its limit.
    """
    changes = ", ".join(w.overrides) if w.overrides else "no changes (the recorded scenario as is)"
    lines = [
        f"what-if: closed loop re-simulated ({w.controller}, {w.scenario.path}) with {changes}",
        f"recorded: {w.recorded_source}",
    ]
    if not w.rows:
        lines.append(f"no [[criteria]] for {w.controller}: nothing to judge")
        return "\n".join(lines)
    table = [("criterion", "limit", "recorded", "what-if")]
    for row in w.rows:
        r, rec = row.result, row.recorded
        if rec is None:
            recorded = "-"
        else:
            recorded = _cell(rec.value, rec.status)
            if rec.limit != r.criterion.limit():
                recorded += f" (limit {rec.limit})"
        what = _cell(r.value, r.status) + (f" ({r.reason})" if r.skipped else "")
        table.append((r.criterion.subject(), r.criterion.limit(), recorded, what))
    widths = [max(len(line[i]) for line in table) for i in range(3)]
    for i, (a, b, c, d) in enumerate(table):
        lines.append(f"  {a:<{widths[0]}}  {b:<{widths[1]}}  {c:<{widths[2]}}  {d}".rstrip())
        if i == 0:
            lines.append("  " + "-" * (sum(widths) + 4 + len("what-if") + 2))
    counts = CriteriaCounts.of(w.results)
    verdict = "FAIL" if counts.failed else "PASS" if counts.judged else "nothing checked"
    lines.append(f"what-if: {verdict} ({counts.line()})")
    return "\n".join(lines)
