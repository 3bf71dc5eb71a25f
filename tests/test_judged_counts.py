"""A criterion counts only when judged (issue 26, item 3).

A criterion the run could not judge (its window beyond the end of the run, a bus metric in a
simulation, a fault metric without fault values) is SKIP: neither passed nor failed. The
verdict needs at least one judged criterion and no judged one failed; the exit codes stay
(0 every judged one passes, 1 one fails, 3 none judged). Every summary ends its criteria
with one line, ``N criteria: J judged, P passed, F failed, K not judged``, and says the same
of the same windows whichever way the scenario ran: ``hil sim`` of a scenario cut to 15 s
skips the windows beyond 15 s as ``hil run --duration 15`` does (it used to fail them on
``measured nan``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import hil
from hil.cli import main
from hil.exitcodes import ALL_SKIPPED, FAILED, OK, criteria_exit_code
from hil.log.reader import read_log
from hil.scenario.config import Criterion, load_scenario
from hil.scenario.criteria import SKIP_BEYOND_RUN, CriteriaCounts, CriterionResult, evaluate_sim
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns

SEC52 = CONFIGS / "paper_sec5_2.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
#: Sec. 5.2 cut to 15 s judges max |y| over [8, 10) alone: [18, 20), [28, 30), [22, 30) and the
#: fault error's [18, 20) start beyond 15 s, max |x2| over [0, 30) ends beyond it.
CUT_S = 15.0
CUT_LINE = "6 criteria: 1 judged, 1 passed, 0 failed, 5 not judged"
CUT_COUNTS = {"total": 6, "judged": 1, "passed": 1, "failed": 0, "not_judged": 5}
CUT_STATUS = ["PASS", "SKIP", "SKIP", "SKIP", "SKIP", "SKIP"]


@pytest.fixture(scope="module")
def cut_scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sec. 5.2 with ``[run] duration = 15``: how ``hil sim`` (which has no --duration) runs it short."""
    text = SEC52.read_text()
    assert "duration = 30.0" in text
    path = tmp_path_factory.mktemp("cut") / "paper_sec5_2_15s.toml"
    path.write_text(text.replace("duration = 30.0", f"duration = {CUT_S}", 1))
    return path


def phase_spans(out: str) -> list[str]:
    """The phase column of the printed phase table; a row of NaN fails here."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().startswith("phase [s]")) + 2
    rows = [line.split() for line in lines[start : lines.index("criteria:")]]
    assert all("nan" not in row for row in rows), rows
    return [row[0] for row in rows]


def criteria_table(out: str) -> list[str]:
    """The printed criteria lines (status and subject, the measured value left out) and the counts line."""
    lines = out.splitlines()
    start = lines.index("criteria:") + 1
    table = []
    for line in lines[start:]:
        if line.startswith("  "):
            status, subject = line.split()[0], line.split("  ")[2].strip()
            # a judged row says what it measured, which differs by transport; a skip says why
            table.append(f"{status} {subject}" + (f": {line.split(': ')[-1]}" if status == "SKIP" else ""))
        else:
            table.append(line)
            break
    return table


def hil_proc(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


# --------------------------------------------------------------------------------------
# the rule, on results made by hand


def _result(status: str) -> CriterionResult:
    c = Criterion("max_abs_y", 0.0, 1.0, max=0.05)
    if status == "SKIP":
        return CriterionResult(c, float("nan"), False, skipped=True, reason=SKIP_BEYOND_RUN)
    return CriterionResult(c, 0.01 if status == "PASS" else 0.1, status == "PASS")


@pytest.mark.parametrize(
    ("statuses", "line", "passes", "code"),
    [
        (["PASS", "SKIP", "SKIP"], "3 criteria: 1 judged, 1 passed, 0 failed, 2 not judged", True, OK),
        (["PASS", "FAIL", "SKIP"], "3 criteria: 2 judged, 1 passed, 1 failed, 1 not judged", False, FAILED),
        (["SKIP", "SKIP"], "2 criteria: 0 judged, 0 passed, 0 failed, 2 not judged", False, ALL_SKIPPED),
        (["FAIL"], "1 criterion: 1 judged, 0 passed, 1 failed, 0 not judged", False, FAILED),
        ([], "0 criteria: 0 judged, 0 passed, 0 failed, 0 not judged", False, OK),
    ],
)
def test_only_judged_criteria_pass_or_fail_and_the_verdict_needs_one_judged(statuses, line, passes, code):
    results = [_result(s) for s in statuses]
    counts = CriteriaCounts.of(results)
    assert counts.line() == line and counts.passes is passes
    assert criteria_exit_code(results) == code  # the documented codes: 0, 1, 3 (0 without criteria)
    assert criteria_exit_code(results, allow_skip=True) == (OK if code == ALL_SKIPPED else code)
    for r, s in zip(results, statuses, strict=True):
        assert (r.status, r.judged, r.passed, r.failed) == (s, s != "SKIP", s == "PASS", s == "FAIL")
        assert r.as_dict()["passed"] is (s == "PASS") and r.as_dict()["judged"] is (s != "SKIP")
    assert counts == CriteriaCounts.of_statuses(statuses)
    with pytest.raises(ValueError, match="unknown criterion status"):
        CriteriaCounts.of_statuses(["PASSED"])


# --------------------------------------------------------------------------------------
# the same scenario cut to 15 s, every way it runs


def test_hil_sim_of_sec5_2_cut_to_15_s_judges_1_criterion_and_skips_5_beyond_the_run(cut_scenario, capsys):
    assert main(["sim", str(cut_scenario)]) == 0
    out = capsys.readouterr().out
    assert "measured nan" not in out and "FAIL" not in out
    table = criteria_table(out)
    assert [row.split()[0] for row in table[:-1]] == CUT_STATUS
    assert all(row.endswith(f": {SKIP_BEYOND_RUN}") for row in table[1:-1])
    assert table[-1] == CUT_LINE


def test_hil_sim_and_hil_run_lockstep_cut_to_15_s_print_the_same_criteria_and_counts(cut_scenario, capsys):
    assert main(["sim", str(cut_scenario)]) == 0
    sim = criteria_table(capsys.readouterr().out)
    run = ["run", str(SEC52), "--bus", "virtual:judged-run", "--lockstep", "--duration", str(CUT_S), "--no-log"]
    assert main(run) == 0
    out = capsys.readouterr().out
    assert criteria_table(out) == sim
    # the 30 s scenario's phases the run reached: [10, 20) cut at 15 s, no row for [20, 30)
    assert phase_spans(out) == ["0-10", "10-15"]
    # the scenario file cut to 15 s runs alike in the loop
    assert main(["run", str(cut_scenario), "--bus", "virtual:judged-file", "--lockstep", "--no-log"]) == 0
    assert criteria_table(capsys.readouterr().out) == sim
    assert sim[-1] == CUT_LINE


def test_hil_test_cut_to_15_s_counts_1_of_6_judged_per_scenario_and_in_total(capsys):
    assert main(["test", str(SEC52), "--bus", "virtual:judged-test", "--duration", str(CUT_S)]) == 0
    out, err = capsys.readouterr()
    assert f"total: {CUT_LINE}; 0 run errors; 1 scenario(s) in " in out
    assert f"{SEC52}: PASS: {CUT_LINE} (" in err
    rows = [line for line in out.splitlines() if line.startswith(str(SEC52))]
    assert [re.split(r"\s{2,}", row)[4] for row in rows] == CUT_STATUS


def test_the_api_run_and_sim_cut_to_15_s_count_1_of_6_judged_and_pass_on_it(tmp_path):
    sc = hil.Scenario.load("paper_sec5_2")
    run = hil.run(sc, bus="virtual", lockstep=True, duration=CUT_S, log=tmp_path / "run.mcap")
    sim = hil.sim(sc.with_(**{"run.duration": CUT_S}))
    for r in (run, sim):
        assert r.criteria_counts.as_dict() == r.summary["criteria_counts"] == CUT_COUNTS
        assert r.criteria_counts.line() == CUT_LINE and f"\n{CUT_LINE}" in r.text
        assert [c.verdict for c in r.criteria] == CUT_STATUS
        assert [c.judged for c in r.criteria] == [True] + [False] * 5
        assert [c.passed for c in r.criteria] == [True] + [False] * 5  # a skip is no pass
        assert r.passed and r.exit_code == 0 and CUT_LINE in repr(r)
    assert [c.reason for c in run.criteria] == [c.reason for c in sim.criteria]
    assert read_log(run.log).summary["criteria_counts"] == CUT_COUNTS


def test_hil_plant_and_hil_control_in_lockstep_cut_to_15_s_say_1_of_6_judged(tmp_path):
    require_private_netns()
    log = tmp_path / "plant.mcap"
    plant = hil_proc("plant", str(SEC52), "--bus", "udp", "--lockstep", "--duration", str(CUT_S), "--log", str(log))
    control = hil_proc("control", str(SEC52), "--bus", "udp", "--lockstep", "--duration", str(CUT_S), "--no-log")
    try:
        p_out, p_err = plant.communicate(timeout=120)
        c_out, c_err = control.communicate(timeout=30)
    finally:
        for p in (plant, control):
            p.kill()
    assert plant.returncode == 0, p_out + p_err
    assert control.returncode == 0, c_out + c_err
    assert criteria_table(p_out) == criteria_table(c_out)
    assert criteria_table(p_out)[-1] == CUT_LINE
    assert phase_spans(p_out) == phase_spans(c_out) == ["0-10", "10-15"]
    summary = read_log(log).summary
    assert summary["criteria_counts"] == CUT_COUNTS and summary["passed"] is True


def test_hil_report_of_the_15_s_sim_and_run_logs_counts_1_of_6_judged(cut_scenario, tmp_path, capsys):
    """The sim log has no criteria in its summary: the report judges its records, and skips as
    the run's summary did."""
    sim_log, run_log = tmp_path / "sim.mcap", tmp_path / "run.mcap"
    assert main(["sim", str(cut_scenario), "--log", str(sim_log)]) == 0
    run = ["run", str(SEC52), "--bus", "virtual:judged-report", "--lockstep", "--duration", str(CUT_S)]
    assert main([*run, "--log", str(run_log)]) == 0
    for log in (sim_log, run_log):
        out = tmp_path / f"report-{log.stem}"
        assert main(["report", str(log), "-o", str(out)]) == 0
        [m] = json.loads((out / "metrics.json").read_text())
        assert m["criteria_counts"] == CUT_COUNTS and m["passed"] is True
        assert [(p["start"], p["end"]) for p in m["phases"]] == [(0.0, 10.0), (10.0, 15.0)]
        assert [c["status"] for c in m["criteria"]] == CUT_STATUS
        assert f"\n{CUT_LINE}.\n" in (out / "metrics.md").read_text()
    capsys.readouterr()


# --------------------------------------------------------------------------------------
# nothing judged


def test_a_run_with_every_window_beyond_its_1_s_has_not_passed_and_exits_3(tmp_path, capsys):
    none_judged = "6 criteria: 0 judged, 0 passed, 0 failed, 6 not judged"
    run = hil.run("paper_sec5_2", duration=1.0)
    assert run.criteria_counts.line() == none_judged
    assert not run.passed and run.exit_code == 3 and run.all_skipped and run.failures == []
    assert "nothing judged" in repr(run)
    short = tmp_path / "one_second.toml"
    short.write_text(SEC52.read_text().replace("duration = 30.0", "duration = 1.0", 1))
    sim = hil.sim(short)
    assert sim.criteria_counts.line() == none_judged and not sim.passed and sim.exit_code == 3
    assert main(["sim", str(short)]) == 3
    out, err = capsys.readouterr()
    assert none_judged in out.splitlines() and "every criterion was skipped" in err
    assert main(["sim", str(short), "--allow-skip"]) == 0


def test_a_full_30_s_simulation_judges_all_6_criteria():
    sc = load_scenario(SEC52)
    results = evaluate_sim(sc, sc.controller, simulate(sc))
    assert CriteriaCounts.of(results).line() == "6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged"
