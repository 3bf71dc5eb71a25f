"""The Python API (issue 19): ``hil.run`` is ``hil run``, to the bit; ``with_`` is ``--set``.

A lockstep run on the virtual bus is deterministic, so the API's run and the command's run
of the same scenario give the same criteria values and a bit-identical u trace.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hil
from hil.log.reader import read_log

ROOT = Path(__file__).resolve().parent.parent


def _hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def cli_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("cli") / "cli.mcap"
    done = _hil("run", "paper_sec5_2", "--bus", "virtual", "--lockstep", "--log", str(log))
    assert done.returncode == 0, done.stdout + done.stderr
    return log


@pytest.mark.timing
def test_run_gives_the_criteria_and_the_u_trace_of_hil_run(cli_log: Path, tmp_path: Path) -> None:
    run = hil.run(hil.Scenario.load("paper_sec5_2"), bus="virtual", lockstep=True, log=tmp_path / "api.mcap")
    cli = read_log(cli_log)
    assert run.passed and run.exit_code == 0
    assert [c.value for c in run.criteria] == [c["value"] for c in cli.summary["criteria"]]
    assert [c.verdict for c in run.criteria] == ["PASS"] * 6
    assert run.criteria_counts.as_dict() == cli.summary["criteria_counts"] == run.summary["criteria_counts"]
    assert (run.criteria_counts.judged, run.criteria_counts.not_judged) == (6, 0)
    assert "\n6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged\n" in run.text
    u_cli = np.array([r["u"] for r in cli.cycles], dtype=float)
    assert len(run.trace) == len(u_cli) == 3000
    assert run.trace.u.tobytes() == u_cli.tobytes()  # bit-identical
    assert run.trace.t.tobytes() == np.array([r["t"] for r in cli.cycles]).tobytes()
    # the figures and counts of the summary, the log's path
    assert run.figures == cli.summary["phases"]
    assert run.counts["cycles"] == run.counts["stepped"] == 3000
    assert run.counts["frames_rejected"] == 0 and run.counts["frames_lost"] == 0
    assert run.log == tmp_path / "api.mcap" and run.log.exists()
    # the API's log replays as hil replay --frames does
    replayed = hil.replay(run.log, frames=True)
    assert replayed.ok, replayed.text
    assert "commands byte-identical, modes identical (3000 cycles" in replayed.text
    assert hil.replay(cli_log, frames=False).text == "3000/3000 cycles bit-identical"


def test_an_unknown_key_is_refused_with_the_message_of_set(cli_log: Path) -> None:
    with pytest.raises(hil.UserError) as exc:
        hil.Scenario.load("paper_sec5_2").with_(**{"nope.key": 1})
    done = _hil("replay", str(cli_log), "--set", "nope.key=1")
    assert done.returncode == 2
    assert done.stderr.strip() == f"hil: error: {exc.value}"
    assert str(exc.value).startswith("--set nope.key: unknown key 'nope' of the scenario; expected one of")


def test_a_refused_value_and_a_missing_file_raise_the_cli_errors() -> None:
    with pytest.raises(hil.UserError, match=r"\(after --set run.ts=-1\)$"):
        hil.Scenario.load("paper_sec5_2").with_(**{"run.ts": -1})
    with pytest.raises(hil.ConfigError) as exc:
        hil.Scenario.load("no_such_scenario")
    done = _hil("run", "no_such_scenario", "--bus", "virtual", "--lockstep")
    assert done.returncode == 2 and done.stderr.strip() == f"hil: error: {exc.value}"
    with pytest.raises(hil.UserError, match="--duration must be > 0 s"):
        hil.run("paper_sec5_2", duration=-1.0)


def test_a_gain_of_one_fails_the_sec5_2_criteria() -> None:
    sc = hil.Scenario.load("paper_sec5_2").with_(**{"controller.anneftcs.k": 1})
    assert sc.config.controller_tables["anneftcs"]["k"] == 1
    run = hil.run(sc, bus="virtual", lockstep=True, duration=20.0)
    assert not run.passed and run.exit_code == 1
    # 20 s: the windows ending at 30 s are not judged; of the three judged one fails
    assert run.criteria_counts.line() == "6 criteria: 3 judged, 2 passed, 1 failed, 3 not judged"
    failed = {c.name: c for c in run.criteria if c.verdict == "FAIL"}
    assert "max_abs_y over [18, 20) s" in failed
    assert failed["max_abs_y over [18, 20) s"].value > 0.05
    assert run.criterion("max_abs_y over [18, 20) s").limit == "<= 0.05"


def test_hil_test_runs_through_the_same_implementation(monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.api.core as api_core
    from hil.campaign.suite import run_scenario

    calls = []
    execute = api_core.execute

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return execute(*args, **kwargs)

    monkeypatch.setattr(api_core, "execute", spy)
    sc = hil.Scenario.load(ROOT / "examples" / "scenarios" / "sec5_2_first_step.toml")
    suite_run = run_scenario(sc.config, hil.api.link_spec("virtual"), None)
    api = hil.run(sc)
    assert len(calls) == 2 and calls[0]["trace"] is False
    assert [r.value for r in suite_run.results] == [c.value for c in api.criteria]
    assert suite_run.error is None and suite_run.verdict().startswith("PASS")


def test_the_assertions_say_what_they_measured_where() -> None:
    r = hil.sim("paper_sec5_2")
    fig = r.max_abs("y", 8, 10)
    assert repr(fig).startswith("max_abs(y) over [8, 10) s = ")
    assert fig <= 0.05 and fig == r.criterion("max_abs_y over [8, 10) s").value
    assert repr(r.time_in("SAFE")) == "time_in(SAFE) over [0, end) s = 0 s"
    assert r.never("SAFE") and repr(r.never("SAFE")).startswith("never(SAFE) over [0, end) s: holds")
    slow = r.settles(within=0.01, band=0.05, after=10.0, end=20.0)
    assert not slow and 2.0 < slow.value < 3.0
    assert repr(slow).startswith("settles(|y| <= 0.05 within 0.01 s after 10 s) over [10, 20) s: FAILS")
    assert r.settles(within=3.0, band=0.05, after=10.0, end=20.0)
    assert r.rms("y", 10, 30) > hil.sim(hil.Scenario.load("paper_sec5_2").with_(**{"controller.anneftcs.k": 20})).rms("y", 10, 30)
    assert len(r.trace.window(8, 10)) == 200


def test_import_hil_stays_small_and_fast() -> None:
    code = (
        "import sys, hil; assert 'hil.api' not in sys.modules and 'numpy' not in sys.modules, sorted(sys.modules); "
        "hil.Scenario; assert 'hil.api' in sys.modules; print(hil.run.__module__, callable(hil.sim))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "hil.api.core True"
    with pytest.raises(AttributeError):
        hil.no_such_name  # noqa: B018
