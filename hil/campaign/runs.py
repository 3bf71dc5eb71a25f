"""The task of one run, executed in a worker process (local pool or Dask worker).

``run_one`` is a module-level function of plain values (scenario text, its path, the
overrides, the seed) returning a flat dict, so it pickles by reference and any worker that
can import ``hil`` runs it; nothing of the parent process (open files, parsed objects) is
needed. The row's metrics are those ``hil sim`` prints: the phase table and the criteria.
"""

from __future__ import annotations

import functools
import time
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.campaign.grid import apply_overrides, run_id
from hil.errors import ConfigError, UserError
from hil.scenario.config import Scenario, scenario_from_dict

if TYPE_CHECKING:  # a worker imports the criteria (numpy) with its first run, not with this module
    from hil.scenario.criteria import CriterionResult

#: Columns every row has, before its parameters; ``elapsed``/``elapsed_simulate`` come last.
HEAD = ("run_id", "seed")
STATUS = ("error", "passed", "judged", "not_judged")  # the verdict and its criteria counts
TIMING = ("elapsed", "elapsed_simulate")


@functools.lru_cache(maxsize=8)
def _parsed(text: str) -> dict[str, Any]:
    """The scenario document, parsed once per worker for all of its runs."""
    return tomllib.loads(text)


def build_scenario(text: str, path: str | Path, overrides: Mapping[str, Any]) -> Scenario:
    """The scenario of ``text`` with ``overrides`` applied, validated as a file would be.

    A ``ConfigError`` is prefixed with the keys set, so that a refused value is traced to
    the ``--set`` that gave it.
    """
    path = Path(path)
    doc = apply_overrides(_parsed(text), overrides)
    try:
        return scenario_from_dict(path, doc, text.encode(), model_dir=path.parent.absolute())
    except ConfigError as exc:
        given = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        raise UserError(f"--set {given}: {exc}") from None


def _span(start: float | None, end: float | None) -> str:
    if start is None and end is None:
        return ""
    return f"@{start or 0:g}-{'end' if end is None else f'{end:g}'}"


def measure(scenario: Scenario, trace: Any) -> dict[str, Any]:
    """Every phase-table figure per fault phase and every criterion's value and verdict.

    Columns: ``<metric>@<start>-<end>`` (e.g. ``max_abs_y@10-20``; a criterion over a fault
    phase shares its column, as it is the same number), ``pass:<metric>@<window><limit>``
    per criterion, ``passed`` (at least one judged and all judged held,
    ``CriteriaCounts.passes``), ``judged`` and ``not_judged`` (the criteria counted). Criteria a simulation cannot judge (bus and timing metrics,
    windows beyond a swept-short ``run.duration``) get no columns, as ``hil sim`` skips them.
    """
    from hil.scenario.criteria import CriteriaCounts, evaluate_sim, phase_table

    row = _phase_columns(ph.__dict__ for ph in phase_table(trace, scenario.fault.phases(scenario.duration)))
    results = evaluate_sim(scenario, scenario.controller, trace)
    _criteria_columns(row, results)
    row.update(_verdict(CriteriaCounts.of(results)))
    return row


def _verdict(counts: Any) -> dict[str, Any]:
    """``passed`` (at least one judged, all judged held) and how many were judged and not: a
    run judged on 1 of 6 criteria passes as one judged on all 6, and the table says which."""
    return {"passed": counts.passes, "judged": counts.judged, "not_judged": counts.not_judged}


def _phase_columns(phases: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Every phase-table figure of each fault phase (a ``PhaseRow``'s fields, as a run's summary
    and ``phase_table`` both give them): ``<metric>@<start>-<end>``."""
    from hil.scenario.criteria import PHASE_METRICS

    return {f"{m}{_span(ph['start'], ph['end'])}": float(ph[m]) for ph in phases for m in PHASE_METRICS}


def _criteria_columns(row: dict[str, Any], results: Sequence[CriterionResult]) -> None:
    """The value and ``pass:`` columns of each judged criterion."""
    for r in results:
        if r.skipped:
            continue
        c = r.criterion
        name = f"{c.metric}{_span(c.start, c.end)}"
        row[name] = float(r.value)
        row[f"pass:{name}{c.limit().replace(' ', '')}"] = bool(r.passed)


def measure_run(done: Any) -> dict[str, Any]:
    """``measure``'s columns from a run in the loop (``hil.api.Run``: its phase table and the
    criteria it judged), plus a PIL run's instructions per step."""
    row = _phase_columns(done.figures)
    from hil.scenario.criteria import CriteriaCounts

    _criteria_columns(row, done.results)
    row.update(_verdict(CriteriaCounts.of(done.results)), passed=bool(done.passed))
    cost = (done.firmware or {}).get("instructions")
    if cost is not None:
        row.update({f"instructions_{k}": cost[k] for k in ("min", "median", "max")})
    return row


def run_one(
    text: str, path: str, overrides: Mapping[str, Any], seed: int | None, firmware: str | None = None
) -> dict[str, Any]:
    """Simulate the scenario with ``overrides``; one flat row of results. ``firmware`` ("sil",
    "pil"): run it in the loop against the C firmware instead, on a program (a board) of its
    own, as ``hil run --firmware ... --lockstep``.

    A run that fails (the plant diverges, a controller refuses a state) is a result of the
    study, not a crash of it: its row carries ``error`` and no metrics. The parent checked
    every run's overrides before starting, so a ``ConfigError`` here would be a bug.
    """
    from hil.sim.simulate import simulate

    t0 = time.perf_counter()
    row: dict[str, Any] = {"run_id": run_id(overrides, seed), "seed": seed, **overrides}
    sim_s = float("nan")
    try:
        scenario = build_scenario(text, path, overrides)
        t1 = time.perf_counter()
        if firmware is not None:
            from hil.api.core import execute

            done = execute(scenario, None, True, trace=False, firmware=firmware, quiet=True)
            sim_s = time.perf_counter() - t1
            row.update({"error": "; ".join(done.failures), **measure_run(done)})
        else:
            trace = simulate(scenario)
            sim_s = time.perf_counter() - t1
            row.update({"error": "", **measure(scenario, trace)})
    except Exception as exc:  # recorded in the row; the other runs go on
        row.update({"error": f"{type(exc).__name__}: {exc}".splitlines()[0], "passed": False})
    row["elapsed"] = time.perf_counter() - t0
    row["elapsed_simulate"] = sim_s
    return row
