"""`hil test`: scenarios as a CI suite (table, exit codes, JUnit XML), and the bus/timing criteria."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from junitparser import Error, Failure, JUnitXml, Skipped
from junitparser.junitparser import SystemOut

from hil.cli import main
from hil.log.reader import read_log
from hil.log.windows import WholeRun
from hil.scenario.config import Criterion, load_scenario
from hil.scenario.criteria import RunFigures, evaluate, rejected_count
from hil.trace import Trace
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns

SEC51 = CONFIGS / "paper_sec5_1_ismc.toml"
SEC52 = CONFIGS / "paper_sec5_2.toml"
TUNED = CONFIGS / "tuned_sec5_2.toml"
SEC52_HEAD = SEC52.read_text().split("[[criteria]]")[0]  # the scenario without its criteria


def scenario(tmp_path: Path, name: str, extra: str, base: str = SEC52_HEAD) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(base + "\n" + extra)
    return path


def criteria(*tables: str) -> str:
    return "".join(f"[[criteria]]\n{t.strip()}\n\n" for t in tables)


def table_rows(out: str) -> dict[str, tuple[str, str, str]]:
    """The printed table as {criterion: (measured, limit, result)}."""
    rows = {}
    for line in out.splitlines()[2:]:
        cells = re.split(r"\s{2,}", line.strip())
        if len(cells) >= 5:
            rows[cells[1]] = (cells[2], cells[3], cells[4])
    return rows


def cases(xml: JUnitXml) -> dict[tuple[str, str], object]:
    return {(suite.name, case.name): case for suite in xml for case in suite}


def test_configs_dir_passes_and_its_junit_is_read_back_by_junitparser(tmp_path, capsys):
    report = tmp_path / "out.xml"
    assert main(["test", str(CONFIGS), "--bus", "virtual:suite", "--junit", str(report)]) == 0
    out, err = capsys.readouterr()
    assert "total: 16 criteria: 16 judged, 16 passed, 0 failed, 0 not judged; 0 run errors; 3 scenario(s)" in out
    # progress: a line as each scenario starts and as it ends, in sorted order
    progress = [line for line in err.splitlines() if line.startswith("[")]
    assert progress == [
        f"[1/3] {SEC51}: running (ismc, lockstep, virtual:suite)",
        progress[1],
        f"[2/3] {SEC52}: running (anneftcs, lockstep, virtual:suite)",
        progress[3],
        f"[3/3] {TUNED}: running (anneftcs, lockstep, virtual:suite)",
        progress[5],
    ]
    assert progress[1].startswith(f"[1/3] {SEC51}: PASS: 2 criteria: 2 judged, 2 passed, 0 failed, 0 not judged (")
    assert progress[3].startswith(f"[2/3] {SEC52}: PASS: 6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged (")
    assert progress[5].startswith(f"[3/3] {TUNED}: PASS: 8 criteria: 8 judged, 8 passed, 0 failed, 0 not judged (")

    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.errors, xml.skipped) == (16, 0, 0, 0)
    suites = list(xml)
    assert [s.name for s in suites] == [str(SEC51), str(SEC52), str(TUNED)]
    assert [(s.tests, s.failures, s.errors, s.skipped) for s in suites] == [
        (2, 0, 0, 0),
        (6, 0, 0, 0),
        (8, 0, 0, 0),
    ]
    assert [c.classname for c in suites[1]] == ["paper_sec5_2"] * 6
    assert [c.name for c in suites[0]] == [
        "max_abs_y over [10, 12) s <= 0.02",
        "rms_y over [12, 20) s >= 0.15",
    ]
    assert all(c.is_passed for s in suites for c in s)
    assert suites[1].time > 0 and math.isclose(sum(c.time for c in suites[1]), suites[1].time, abs_tol=0.01)
    assert "cycles: 3000 run, 3000 with a fresh state" in suites[1].child(SystemOut).text
    assert {p.name: p.value for p in suites[1].properties()} == {
        "bus": "virtual:suite",
        "controller": "anneftcs",
        "duration": "30",
    }
    assert not [p for p in tmp_path.iterdir() if p.name != "out.xml"]  # no temp file left behind


def test_an_impossible_criterion_fails_and_its_failure_carries_measured_value_and_limit(tmp_path, capsys):
    strict = tmp_path / "strict.toml"
    strict.write_text(SEC51.read_text().replace("max = 0.02", "max = 1e-9"))
    report = tmp_path / "r.xml"
    assert main(["test", str(strict), "--bus", "virtual", "--junit", str(report)]) == 1
    out = capsys.readouterr().out
    measured, limit, result = table_rows(out)["max_abs_y over [10, 12) s"]
    assert (limit, result) == ("<= 1e-09", "FAIL") and 1e-9 < float(measured) < 0.02
    assert table_rows(out)["rms_y over [12, 20) s"][2] == "PASS"
    assert "total: 2 criteria: 2 judged, 1 passed, 1 failed, 0 not judged; 0 run errors" in out

    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.errors) == (2, 1, 0)
    case = cases(xml)[(str(strict), "max_abs_y over [10, 12) s <= 1e-09")]
    [failure] = case.result
    assert isinstance(failure, Failure) and failure.type == "criterion"
    assert failure.message == f"measured {measured}, limit <= 1e-09"


def test_a_bad_toml_in_a_directory_is_one_line_naming_it_and_exit_2_before_any_run(tmp_path, capsys):
    (tmp_path / "a_good.toml").write_text(SEC51.read_text())
    bad = tmp_path / "b_bad.toml"
    bad.write_text(SEC51.read_text().replace("k = 3.0", "k = [3.0"))
    assert main(["test", str(tmp_path), "--bus", "virtual"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hil: error: {bad}: not valid TOML")


def test_a_directory_without_scenarios_and_an_unwritable_report_are_usage_errors(tmp_path, capsys):
    assert main(["test", str(tmp_path), "--bus", "virtual"]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"hil: error: {tmp_path}: no *.toml scenario files in this directory"
    )
    report = tmp_path / "no" / "such" / "r.xml"
    assert main(["test", str(SEC51), "--bus", "virtual", "--junit", str(report)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "no such directory" in err


def test_every_criterion_skipped_exits_3_and_0_with_allow_skip(tmp_path, capsys):
    report = tmp_path / "skip.xml"
    argv = ["test", str(CONFIGS), "--bus", "virtual", "--duration", "2", "--junit", str(report)]
    assert main(argv) == 3
    out, err = capsys.readouterr()
    assert "total: 16 criteria: 0 judged, 0 passed, 0 failed, 16 not judged; 0 run errors" in out
    assert f"{SEC52}: SKIP: 6 criteria: 0 judged, 0 passed, 0 failed, 6 not judged (" in err
    assert "every criterion was skipped" in err and "--allow-skip" in err
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.skipped) == (16, 0, 16)
    [skipped] = cases(xml)[(str(SEC52), "rms_y over [22, 30) s <= 0.08")].result
    assert isinstance(skipped, Skipped) and skipped.message == "window beyond the end of the run"
    assert main([*argv, "--allow-skip"]) == 0


def test_run_and_sim_exit_3_when_every_criterion_skips_and_0_with_allow_skip(tmp_path, capsys):
    run = ["run", str(SEC52), "--bus", "virtual", "--lockstep", "--duration", "1", "--no-log"]
    assert main(run) == 3
    assert main([*run, "--allow-skip"]) == 0
    bus_only = scenario(tmp_path, "bus_only", criteria('metric = "overruns"\nmax = 0'))
    assert main(["sim", str(bus_only)]) == 3
    assert "SKIP  overruns  <= 0: no bus in a simulation" in capsys.readouterr().out
    assert main(["sim", str(bus_only), "--allow-skip"]) == 0


def test_no_criteria_at_all_is_0_with_a_notice(tmp_path, capsys):
    plain = scenario(tmp_path, "plain", "")
    assert main(["test", str(plain), "--bus", "virtual", "--duration", "0.5"]) == 0
    out, err = capsys.readouterr()
    assert f"notice: {plain}: no [[criteria]] for anneftcs: nothing was checked" in err
    assert "total: 0 criteria: 0 judged, 0 passed, 0 failed, 0 not judged; 0 run errors; 1 scenario(s)" in out


BUS_CRITERIA = criteria(
    'metric = "safe_cycles"\nmax = 0',
    'metric = "overruns"\nmax = 0',
    'metric = "rejected_frames"\nmax = 0',
    'metric = "lost_frames"\nmax = 0',
    'metric = "max_state_age"\nmax = 1.0',
    'metric = "wake_lateness_p99"\nstart = 1.0\nmax = 0.001',
)


@pytest.mark.timing
def test_bus_and_timing_criteria_measure_zeros_in_a_clean_lockstep_run(tmp_path, capsys):
    # The plant's first state is confirmed by its re-send (E2E synchronisation, not a reject).
    path = scenario(tmp_path, "bus", BUS_CRITERIA)
    assert main(["test", str(path), "--bus", "virtual", "--duration", "3"]) == 0
    rows = table_rows(capsys.readouterr().out)
    for name in ("safe_cycles", "overruns", "rejected_frames", "lost_frames"):
        assert rows[name] == ("0", "<= 0", "PASS")
    # lockstep: the cycle runs as the state arrives, so no lateness, and the state is a little old
    assert rows["wake_lateness_p99 over [1, end) s"] == ("0", "<= 0.001", "PASS")
    age = float(rows["max_state_age"][0])
    assert 0 < age < 1.0 and math.isfinite(age)


def test_a_watchdog_tripping_every_cycle_is_counted_by_safe_cycles_whole_run_and_windowed(tmp_path):
    path = scenario(
        tmp_path,
        "safe",
        # No command may leave: every computed u is a command fault, SAFE from cycle 0 on. (A
        # tiny max_state_age would not do: lockstep's watchdog runs on the plant's logical time.)
        "[hil.plausibility]\nu = [-1e-9, 1e-9]\n\n"
        + criteria(
            'metric = "safe_cycles"\nmax = 0', 'metric = "safe_cycles"\nstart = 0.5\nend = 1.0\nmax = 0'
        ),
    )
    report = tmp_path / "safe.xml"
    assert main(["test", str(path), "--bus", "virtual", "--duration", "1", "--junit", str(report)]) == 1
    by_name = cases(JUnitXml.fromfile(str(report)))
    [whole] = by_name[(str(path), "safe_cycles <= 0")].result
    [window] = by_name[(str(path), "safe_cycles over [0.5, 1) s <= 0")].result
    assert whole.message == "measured 100, limit <= 0"
    assert window.message == "measured 50, limit <= 0"


@pytest.mark.parametrize("key", ["start", "end"])
def test_a_window_on_a_whole_run_count_is_a_config_error_naming_file_criterion_and_key(tmp_path, capsys, key):
    path = scenario(
        tmp_path,
        "win",
        criteria('metric = "overruns"\nmax = 0', f'metric = "lost_frames"\n{key} = 1.0\nmax = 0'),
    )
    assert main(["test", str(path), "--bus", "virtual"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [
        f"hil: error: {path}: [[criteria]] #2 {key}: lost_frames counts the whole run: it takes no '{key}'"
    ]


def test_trace_metrics_still_need_their_window(tmp_path, capsys):
    path = scenario(tmp_path, "nowin", criteria('metric = "rms_y"\nstart = 1.0\nmax = 1'))
    assert main(["sim", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == f"hil: error: {path}: [[criteria]] #1: missing value for 'end': expected a time in s > start"
    )


@pytest.mark.timing
def test_a_crashing_plant_is_an_error_testcase_and_the_next_scenario_still_runs(
    tmp_path, monkeypatch, capsys
):
    import hil.sim.plant

    advance = hil.sim.plant.PlantSimulator.advance
    calls = {"n": 0}

    def crash_on_the_50th_step(self, u):
        calls["n"] += 1
        if calls["n"] == 50:
            raise RuntimeError("plant model blew up")
        return advance(self, u)

    monkeypatch.setattr(hil.sim.plant.PlantSimulator, "advance", crash_on_the_50th_step)
    crashing = scenario(
        tmp_path, "a_crash", "[hil]\npeer_timeout = 0.5\n\n" + criteria('metric = "overruns"\nmax = 0')
    )
    (tmp_path / "b_fine.toml").write_text(SEC51.read_text())
    report = tmp_path / "crash.xml"
    assert main(["test", str(tmp_path), "--bus", "virtual", "--junit", str(report)]) == 1
    out = capsys.readouterr().out
    assert "ERROR  the plant emulator failed: RuntimeError('plant model blew up')" in out
    assert "total: 2 criteria: 2 judged, 2 passed, 0 failed, 0 not judged; 1 run errors; 2 scenario(s)" in out
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.errors) == (3, 0, 1)
    crash_suite, fine_suite = list(xml)
    assert (crash_suite.tests, crash_suite.errors, fine_suite.tests, fine_suite.errors) == (1, 1, 2, 0)
    [error] = cases(xml)[(str(crashing), "run")].result
    assert isinstance(error, Error) and "plant model blew up" in error.message


def test_over_udp_in_two_processes_with_one_log_per_scenario(tmp_path):
    require_private_netns()
    logs = tmp_path / "logs"
    report = tmp_path / "udp.xml"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "test", str(SEC51), str(SEC52), "--bus", "udp", "--duration", "12",
         "--junit", str(report), "--log-dir", str(logs)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    # 12 s covers [10, 12) of sec. 5.1 and [8, 10) of sec. 5.2; the other windows lie beyond
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "total: 8 criteria: 2 judged, 2 passed, 0 failed, 6 not judged; 0 run errors; 2 scenario(s)" in proc.stdout
    xml = JUnitXml.fromfile(str(report))
    assert (xml.tests, xml.failures, xml.errors, xml.skipped) == (8, 0, 0, 6)
    assert sorted(p.name for p in logs.iterdir()) == ["paper_sec5_1_ismc.mcap", "paper_sec5_2.mcap"]
    summary = read_log(logs / "paper_sec5_1_ismc.mcap").summary
    assert [(c["criterion"], c["max"], c["min"], c["passed"], c["judged"]) for c in summary["criteria"]] == [
        ("max_abs_y over [10, 12) s <= 0.02", 0.02, None, True, True),
        ("rms_y over [12, 20) s >= 0.15", None, 0.15, False, False),  # not judged: neither passed nor failed
    ]
    assert summary["criteria"][1]["reason"] == "window beyond the end of the run"
    assert summary["criteria_counts"] == {"total": 2, "judged": 1, "passed": 1, "failed": 0, "not_judged": 1}


def test_rejected_frames_counts_every_reject_reason_even_ones_it_does_not_know():
    stats = {"accepted": 500, "lost": 2, "bad_crc": 1, "stale": 3, "reason_added_later": 4}
    assert rejected_count(stats) == 8


def _records(modes: str, lateness: list[float], ages: list[float | None]) -> list[dict]:
    return [
        {"t": k * 0.5, "mode": {"R": "RUN", "S": "SAFE"}[m], "lateness": lateness[k], "state_age": ages[k]}
        for k, m in enumerate(modes)
    ]


def test_cycle_metrics_over_a_window_use_the_cycle_records_in_it():
    records = _records("RSSRSR", [0.0, 0.004, 0.001, 0.002, 0.0, 0.009], [None, 0.01, 0.03, 0.02, 0.05, 0.01])
    stats = SimpleNamespace(cycles=6, overruns=1, safe_cycles=3)
    run = RunFigures.of(stats, {"accepted": 10, "lost": 2, "bad_crc": 1}, ts=0.5)
    assert (run.end, run.overruns, run.lost_frames, run.rejected_frames) == (3.5, 1, 2, 1)

    def measured(metric: str, start: float | None = None, end: float | None = None) -> float:
        [r] = evaluate(
            WholeRun(Trace.from_rows("empty", []), records), [Criterion(metric, start, end, max=1e9)], run
        )
        return r.value

    assert measured("safe_cycles") == 3
    assert measured("safe_cycles", 1.0, 2.0) == 1  # t = 1.0 (SAFE), 1.5 (RUN)
    assert measured("safe_cycles", start=1.0) == 2
    assert measured("max_state_age") == 0.05
    assert measured("max_state_age", end=1.0) == 0.01  # t = 0 has no state yet
    assert measured("wake_lateness_p99", 1.0, 2.0) == pytest.approx(0.001 + 0.99 * 0.001)
    assert measured("overruns") == 1 and measured("lost_frames") == 2 and measured("rejected_frames") == 1


def test_a_window_with_no_cycles_in_it_fails_and_one_beyond_the_run_is_skipped():
    run = RunFigures.of(SimpleNamespace(cycles=2, overruns=0, safe_cycles=0), {}, 0.5)
    empty, beyond = evaluate(
        WholeRun(Trace.from_rows("empty", []), _records("RR", [0, 0], [None, None])),
        [Criterion("max_state_age", None, None, max=1.0), Criterion("safe_cycles", 2.0, None, max=0)],
        run,
    )
    assert math.isnan(empty.value) and empty.status == "FAIL" and empty.judged and empty.failed
    assert beyond.status == "SKIP" and beyond.reason == "window beyond the end of the run"
    assert not beyond.judged and not beyond.passed and not beyond.failed


def test_the_summary_of_hil_run_gives_each_criterion_its_limits(tmp_path):
    from hil.links.can.bus import parse_bus_spec
    from hil.nodes.runner import run_hil, summarize

    sc = load_scenario(scenario(tmp_path, "lim", criteria('metric = "overruns"\nmax = 0\nmin = 0')))
    outcome, _ = run_hil(sc, parse_bus_spec("virtual:limits"), True, 0.5)
    text, passed, data = summarize(sc, outcome)
    assert passed and "PASS  overruns  measured 0, limit <= 0 and >= 0" in text
    assert data["criteria"] == [
        {"criterion": "overruns <= 0 and >= 0", "metric": "overruns", "value": 0.0, "max": 0.0, "min": 0.0,
         "passed": True, "judged": True, "skipped": False, "reason": ""}
    ]  # fmt: skip
    assert data["criteria_counts"] == {"total": 1, "judged": 1, "passed": 1, "failed": 0, "not_judged": 0}
    assert "\n1 criterion: 1 judged, 1 passed, 0 failed, 0 not judged\n" in text
