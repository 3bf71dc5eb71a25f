"""``hil test``: scenarios run one after the other in lockstep, judged as one suite.

Every scenario goes through the machinery of ``hil run`` (``run_hil``, ``evaluate_run``,
``summarize``). A run that fails (peer lost, plant crash) becomes an error of that
scenario, and the suite goes on with the next one.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from hil.errors import UserError
from hil.exitcodes import FAILED, INTERRUPTED, criteria_exit_code, no_criteria_notice
from hil.links.can.bus import BusSpec
from hil.scenario.config import Scenario, load_scenario, scenario_file
from hil.scenario.criteria import CriteriaCounts, CriterionResult


@dataclass
class ScenarioRun:
    """One scenario of the suite: its criteria results, or why the run failed."""

    scenario: Scenario
    results: list[CriterionResult] = field(default_factory=list)
    summary: str = ""  # the run's printed summary
    error: str | None = None  # why the run failed; None when it ran to the end
    error_type: str = ""
    error_detail: str = ""  # a traceback, for errors that are not the user's
    seconds: float = 0.0
    interrupted: bool = False

    @property
    def name(self) -> str:
        return str(self.scenario.path)

    @property
    def criteria_counts(self) -> CriteriaCounts:
        return CriteriaCounts.of(self.results)

    def counts(self) -> dict[str, int]:
        """The JUnit counts: criteria passed, failed, skipped (not judged), and run errors."""
        c = self.criteria_counts
        return {"passed": c.passed, "failed": c.failed, "skipped": c.not_judged, "errors": int(self.error is not None)}

    def verdict(self) -> str:
        """``PASS``/``FAIL``/``SKIP`` (nothing judged) and the counts line, or the run's error."""
        c = self.criteria_counts
        if self.error is not None:
            return f"ERROR: {self.error}"
        word = "FAIL" if c.failed else "SKIP" if self.results and not c.judged else "PASS"
        return f"{word}: {c.line()}"


def scenario_files(paths: Sequence[str | Path]) -> list[Path]:
    """Files (or built-in scenario names) as given, directories as their ``*.toml`` files
    sorted; each file once."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.toml"))
            if not found:
                raise UserError(f"{p}: no *.toml scenario files in this directory")
            out += found
        else:
            out.append(scenario_file(p))  # a missing file is refused by load_scenario, naming it
    return list(dict.fromkeys(out))


def load_scenarios(paths: Sequence[str | Path]) -> list[Scenario]:
    """Every scenario validated before any runs: the first bad file raises ``ConfigError``."""
    return [load_scenario(p) for p in scenario_files(paths)]


def log_paths(scenarios: Sequence[Scenario], log_dir: Path) -> list[Path]:
    """``DIR/<stem>.mcap`` per scenario; equal stems (from different directories) get ``-2``, ``-3``."""
    seen: dict[str, int] = {}
    out = []
    for sc in scenarios:
        n = seen[sc.path.stem] = seen.get(sc.path.stem, 0) + 1
        out.append(log_dir / (f"{sc.path.stem}.mcap" if n == 1 else f"{sc.path.stem}-{n}.mcap"))
    return out


def run_scenario(
    scenario: Scenario,
    spec: BusSpec | None,
    duration: float | None,
    log: Path | None = None,
    firmware: str | None = None,
) -> ScenarioRun:
    """One lockstep run as ``hil run`` does it (``hil.api.core.execute``, the one implementation
    behind ``hil.run`` too; ``firmware``: as ``hil run --firmware --lockstep``); a failed run is
    returned, not raised."""
    from hil.api.core import execute

    start = time.monotonic()
    try:
        done = execute(scenario, spec, True, duration, log, trace=False, bus_label=str(spec), firmware=firmware)
    except Exception as exc:  # this scenario's failure, reported as such; the suite goes on
        detail = "" if isinstance(exc, UserError) else traceback.format_exc()
        return ScenarioRun(
            scenario,
            error=str(exc) or type(exc).__name__,
            error_type=type(exc).__name__,
            error_detail=detail,
            summary=detail or str(exc),
            seconds=time.monotonic() - start,
        )
    results, plant_code = done.results, done.plant_code
    run = ScenarioRun(scenario, results, done.text, seconds=done.seconds, interrupted=done.interrupted)
    if done.interrupted:
        run.error, run.error_type = "interrupted", "Interrupted"
    elif done.bus_down:  # an error of this scenario's run (exit 1), as a plant that failed is
        run.error, run.error_type = f"bus {done.bus_down}", "BusDown"
    elif plant_code not in (0, -15):  # -15: the plant ended by our SIGTERM after the run
        run.error, run.error_type = f"the plant emulator exited with code {plant_code}", "PlantExit"
    elif done.failures:  # no samples, no controller, a diverging plant, a firmware that crashed
        run.error, run.error_type = "; ".join(done.failures), "Failed"
    return run


def run_suite(
    scenarios: Sequence[Scenario],
    spec: BusSpec | None,
    duration: float | None = None,
    log_dir: Path | None = None,
    progress: TextIO | None = None,
    firmware: str | None = None,
) -> list[ScenarioRun]:
    """Run the scenarios one after the other, a line on ``progress`` as each starts and ends.
    ``firmware`` ("sil", "pil"): each against the C firmware (``spec`` unused).

    An interrupted run (SIGINT/SIGTERM) ends the suite there.
    """
    out = progress if progress is not None else sys.stderr
    logs: list[Path | None] = [None] * len(scenarios)
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        logs = list(log_paths(scenarios, log_dir))
    runs: list[ScenarioRun] = []
    for i, (sc, log) in enumerate(zip(scenarios, logs), 1):
        tag = f"[{i}/{len(scenarios)}] {sc.path}"
        where_to = f"firmware {firmware}" if firmware is not None else str(spec)
        print(f"{tag}: running ({sc.controller}, lockstep, {where_to})", file=out, flush=True)
        run = run_scenario(sc, spec, duration, log, firmware)
        runs.append(run)
        where = f", log {log}" if log is not None else ""
        print(f"{tag}: {run.verdict()} ({run.seconds:.1f} s{where})", file=out, flush=True)
        if not run.results and run.error is None:
            print(no_criteria_notice(sc.path, sc.controller), file=out)
        if run.interrupted:
            break
    return runs


def suite_exit_code(runs: Sequence[ScenarioRun], allow_skip: bool = False) -> int:
    """130 interrupted; 1 on a run error or failed criterion; 3 when all skipped; else 0."""
    if any(r.interrupted for r in runs):
        return INTERRUPTED
    if any(r.error is not None for r in runs):
        return FAILED
    return criteria_exit_code([c for r in runs for c in r.results], allow_skip)


def format_table(runs: Sequence[ScenarioRun]) -> str:
    """One row per criterion (one per failed run), then the total line: the criteria counts of
    the whole suite (``CriteriaCounts.line``), its run errors, scenarios and time."""
    rows = [("scenario", "criterion", "measured", "limit", "result")]
    for run in runs:
        for r in run.results:
            note = f"  {r.reason}" if r.skipped else ""
            rows.append(
                (run.name, r.criterion.subject(), r.measured or "-", r.criterion.limit(), r.status + note)
            )
        if run.error is not None:
            rows.append((run.name, "(run)", "-", "-", f"ERROR  {run.error}"))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)) + "  " + row[4] for row in rows]
    lines.insert(1, "-" * max(len(line) for line in lines))
    counts = CriteriaCounts.of(c for r in runs for c in r.results)
    errors = sum(r.error is not None for r in runs)
    seconds = sum(r.seconds for r in runs)
    lines.append(f"total: {counts.line()}; {errors} run errors; {len(runs)} scenario(s) in {seconds:.1f} s")
    return "\n".join(lines)
