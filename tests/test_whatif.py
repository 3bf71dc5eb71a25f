"""``hil replay --set`` checks its keys (issue 10), and ``--closed-loop`` answers what-if questions.

A cycle-record replay feeds recorded states, so it cannot say whether a changed gain would
still pass; ``--closed-loop`` re-simulates and prints the criteria beside the recorded run's.
Every table number is checked against an independent ``simulate`` of the changed scenario.
"""

from __future__ import annotations

import re
import tomllib

import pytest

import hil.diagnose.replay
from hil.cli import main
from hil.diagnose.replay import scenario_from_log
from hil.log.reader import read_log
from hil.scenario.config import scenario_from_dict
from hil.scenario.criteria import evaluate
from hil.scenario.overrides import apply_overrides
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS

SEC52 = CONFIGS / "paper_sec5_2.toml"
SUBJECTS = [
    "max_abs_y over [8, 10) s",
    "max_abs_y over [18, 20) s",
    "max_abs_y over [28, 30) s",
    "rms_y over [22, 30) s",
    "max_abs_x2 over [0, 30) s",
    "max_abs_fault_error over [18, 20) s",
]


@pytest.fixture(scope="module")
def hil_log(tmp_path_factory):
    """A Sec. 5.2 ANNEFTCS lockstep HIL run: its summary holds the recorded criteria."""
    path = tmp_path_factory.mktemp("whatif") / "run.mcap"
    assert main(["run", str(SEC52), "--bus", "virtual:whatif-test", "--lockstep", "--log", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """A ``hil sim --log`` of Sec. 5.2: no criteria in its summary, only cycle records."""
    path = tmp_path_factory.mktemp("whatif") / "sim.mcap"
    assert main(["sim", str(SEC52), "--log", str(path)]) == 0
    return path


def simulated(*changes: tuple[tuple[str, ...], object]) -> list:
    """The Sec. 5.2 criteria of an independent simulation with ``changes`` written into the file."""
    doc = tomllib.loads(SEC52.read_text())
    for parts, value in changes:
        node = doc
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    sc = scenario_from_dict(SEC52, doc)
    return evaluate(simulate(sc), sc.criteria_for("anneftcs"))


def table(out: str) -> dict[str, tuple[str, float, str, float, str]]:
    """subject -> (limit, recorded value, status, what-if value, status) of the printed table."""
    rows = {}
    for line in out.splitlines():
        cells = re.split(r"\s{2,}", line.strip())
        if len(cells) == 4 and cells[0] in SUBJECTS:
            (rv, rs), (wv, ws) = (c.split() for c in cells[2:])
            rows[cells[0]] = (cells[1], float(rv), rs, float(wv), ws)
    return rows


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1 and lines[0].startswith("hil: error: ")
    return lines[0]


def test_closed_loop_k14_passes_beside_the_recorded_run(hil_log, capsys):
    assert main(["replay", str(hil_log), "--closed-loop", "--set", "controller.anneftcs.k=14"]) == 0
    out = capsys.readouterr().out
    rows = table(out)
    assert list(rows) == SUBJECTS
    recorded = {d["criterion"]: d for d in read_log(hil_log).summary["criteria"]}
    for r in simulated((("controller", "anneftcs", "k"), 14.0)):
        limit, rv, rs, wv, ws = rows[r.criterion.subject()]
        assert limit == r.criterion.limit()
        assert wv == pytest.approx(r.value, rel=1e-5) and ws == "PASS" and r.passed
        rec = recorded[r.criterion.describe()]
        assert rv == pytest.approx(rec["value"], rel=1e-5) and rs == "PASS"
    assert rows["max_abs_y over [18, 20) s"][3] == pytest.approx(0.0134544, rel=1e-5)
    assert rows["max_abs_y over [18, 20) s"][1] == pytest.approx(0.01823, rel=1e-5)  # CAN-quantised
    assert "what-if: PASS (6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged)" in out
    assert "recorded: the log's summary" in out


def test_closed_loop_k1_fails_the_criterion_at_18_to_20_s(hil_log, capsys):
    assert main(["replay", str(hil_log), "--closed-loop", "--set", "controller.anneftcs.k=1"]) == 1
    out = capsys.readouterr().out
    rows = table(out)
    expected = simulated((("controller", "anneftcs", "k"), 1.0))
    assert [r.status for r in expected] == ["PASS", "FAIL", "PASS", "PASS", "PASS", "PASS"]
    for r in expected:
        _limit, _rv, rs, wv, ws = rows[r.criterion.subject()]
        assert wv == pytest.approx(r.value, rel=1e-5) and ws == r.status and rs == "PASS"
    assert rows["max_abs_y over [18, 20) s"][3] == pytest.approx(0.212089, rel=1e-5)  # > 0.05
    assert "what-if: FAIL (6 criteria: 6 judged, 5 passed, 1 failed, 0 not judged)" in out


def test_closed_loop_without_set_is_the_recorded_scenario_as_hil_sim_runs_it(sim_log, capsys):
    assert main(["replay", str(sim_log), "--closed-loop"]) == 0
    out = capsys.readouterr().out
    rows = table(out)
    assert "recorded: computed from the log's 3000 cycle records" in out
    for r in simulated():
        _limit, rv, rs, wv, ws = rows[r.criterion.subject()]
        assert rv == wv == pytest.approx(r.value, rel=1e-5) and rs == ws == "PASS"
    assert rows["rms_y over [22, 30) s"][3] == pytest.approx(0.0186466, rel=1e-5)


def test_closed_loop_admits_a_changed_sample_period(hil_log, capsys):
    assert main(["replay", str(hil_log), "--closed-loop", "--set", "run.ts=0.02"]) == 0
    rows = table(capsys.readouterr().out)
    for r in simulated((("run", "ts"), 0.02)):
        assert rows[r.criterion.subject()][3] == pytest.approx(r.value, rel=1e-5)
    assert rows["rms_y over [22, 30) s"][3] == pytest.approx(0.0324739, rel=1e-5)


@pytest.mark.parametrize("closed_loop", [False, True])
def test_a_key_of_the_controller_the_run_did_not_use_is_refused(hil_log, capsys, closed_loop):
    argv = ["replay", str(hil_log), "--set", "controller.ismc.k=5"] + ["--closed-loop"] * closed_loop
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert "controller.ismc.k" in line and "'anneftcs', not 'ismc'" in line


def test_a_key_changing_what_the_recorded_inputs_mean_needs_closed_loop(hil_log, capsys):
    for key in ("run.ts=0.02", "run.substeps=20", "fault.profile=paper_eq18", "plant.model=system17"):
        assert main(["replay", str(hil_log), "--set", key]) == 2
        line = one_error_line(capsys)
        assert f"--set {key.split('=')[0]}: changes what the recorded inputs mean" in line
        assert "--closed-loop" in line


def test_an_unknown_key_is_refused_naming_it(hil_log, capsys):
    assert main(["replay", str(hil_log), "--set", "controller.anneftcs.nonsense=1"]) == 2
    line = one_error_line(capsys)
    assert "--set controller.anneftcs.nonsense: unknown key 'nonsense'" in line and "learning_rate" in line
    assert main(["replay", str(hil_log), "--set", "hil.nonsense=1"]) == 2
    assert "unknown key 'nonsense' of the table [hil]" in one_error_line(capsys)


def test_a_key_the_logs_config_lacks_but_the_format_knows_is_added(hil_log, capsys):
    contents = read_log(hil_log)
    assert "[hil]" not in contents.attachments["config.toml"].decode()
    sets = ["hil.safe_command=0.5", "hil.plausibility.du_rate=500"]
    sc = scenario_from_log(contents.attachments, hil_log, sets)
    assert sc.hil.safe_command == 0.5 and sc.hil.plausibility.du_rate == 500.0
    argv = ["replay", str(hil_log), "--fast"] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 0  # no cycle of the run was in SAFE: the safe command is never compared
    assert capsys.readouterr().out.strip() == "3000/3000 cycles bit-identical"


def test_apply_overrides_for_other_callers_checks_keys_but_not_replay_rules():
    doc = tomllib.loads(SEC52.read_text())
    sc = apply_overrides(doc, ["run.ts=0.02", "controller.ismc.k=5"], SEC52)
    assert sc.ts == 0.02 and sc.controller_tables["ismc"]["k"] == 5
    with pytest.raises(hil.diagnose.replay.UserError, match="unknown key 'tss' of the table \\[run\\]"):
        apply_overrides(tomllib.loads(SEC52.read_text()), ["run.tss=0.02"], SEC52)
    assert not hasattr(hil.diagnose.replay, "_set")  # one implementation, in hil.scenario.overrides
