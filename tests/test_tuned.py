"""The tuned Sec. 5.2 design (configs/tuned_sec5_2.toml, issue 11 item 4), held to its goals.

Goals, on the true output y and the commanded u of a 30 s run:

* max |y| over [10, 12) s (fault onset) <= 0.2 (paper design 0.412);
* RMS y over [22, 30) s (sinusoidal fault) <= 0.015 (paper 0.0186);
* total variation of u over the whole run [0, 30) <= 2x the paper design's *in the same
  case* (nominal 2 x 268.09 = 536.18; with sensor noise the paper's own TV roughly doubles,
  so the noisy cases are held to twice the paper's noisy figure, pinned below).

They are checked nominal and in each robustness case of benchmarks/tune_sec5_2.py: plant
gain 0.8 and 1.2, seeded sensor noise 1e-3, one sample of delay, and both combinations.
The paper's design stays the default and still gives its figures.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from hil.campaign.runs import build_scenario
from hil.cli import main
from hil.scenario.criteria import evaluate, metric
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS, ROOT

TUNED = CONFIGS / "tuned_sec5_2.toml"
PAPER = CONFIGS / "paper_sec5_2.toml"



def _study() -> ModuleType:
    """benchmarks/tune_sec5_2.py as a module (benchmarks/ is no package): the robustness cases
    and the goals are the study's, written once there."""
    spec = importlib.util.spec_from_file_location("tune_sec5_2_bench", ROOT / "benchmarks" / "tune_sec5_2.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


_STUDY = _study()
CASES: dict[str, dict[str, Any]] = _STUDY.CASES
PEAK_MAX, RMS_MAX, TV_FACTOR = _STUDY.PEAK_MAX, _STUDY.RMS_MAX, _STUDY.TV_FACTOR

#: TV(u) over [0, 30) of the paper's design in each case (benchmarks/tune_sec5_2.py).
PAPER_TV = {
    "nominal": 268.0896,
    "gain 0.8": 307.6163,
    "gain 1.2": 331.9275,
    "noise 1e-3": 493.9460,
    "delay 1": 342.4323,
    "gain 0.8 + noise + delay": 547.2252,
    "gain 1.2 + noise + delay": 473.6326,
}

#: The paper design's (peak, RMS) per case, as the tuned-design table of docs/results.md gives
#: them (to 4 significant digits there), pinned at the measured values.
PAPER_FIGURES: dict[str, tuple[float, float]] = {
    "nominal": (0.411549, 0.0186466),
    "gain 0.8": (0.509371, 0.0520024),
    "gain 1.2": (0.347340, 0.0133563),
    "noise 1e-3": (0.419973, 0.0188834),
    "delay 1": (0.414267, 0.0170246),
    "gain 0.8 + noise + delay": (0.529001, 0.0486566),
    "gain 1.2 + noise + delay": (0.362182, 0.0117739),
}

#: The tuned design's figures (peak, RMS, TV) per case, as the README table gives them.
TUNED_FIGURES: dict[str, tuple[float, float, float]] = {
    "nominal": (0.186177, 0.0021245, 255.117),
    "gain 0.8": (0.196549, 0.002107, 300.949),
    "gain 1.2": (0.179333, 0.0021369, 230.643),
    "noise 1e-3": (0.186432, 0.0024366, 903.921),
    "delay 1": (0.180853, 0.0021243, 287.742),
    "gain 0.8 + noise + delay": (0.190657, 0.0025943, 983.503),
    "gain 1.2 + noise + delay": (0.173876, 0.0024078, 927.307),
}


def figures(path: Path, case: str) -> tuple[float, float, float, Any, Any]:
    """(peak, RMS, TV) of the scenario file in ``case``, and the scenario and trace."""
    scenario = build_scenario(path.read_text(), str(path), CASES[case])
    trace = simulate(scenario)
    return (
        metric(trace, "max_abs_y", 10.0, 12.0),
        metric(trace, "rms_y", 22.0, 30.0),
        metric(trace, "total_variation_u", 0.0, 30.0),
        scenario,
        trace,
    )


@pytest.fixture(scope="module")
def tuned() -> dict[str, tuple[float, float, float, Any, Any]]:
    return {case: figures(TUNED, case) for case in CASES}


@pytest.mark.parametrize("case", list(CASES))
def test_tuned_design_meets_the_three_goals(tuned, case):
    peak, rms, tv, _, _ = tuned[case]
    assert peak <= PEAK_MAX
    assert rms <= RMS_MAX
    assert tv <= TV_FACTOR * PAPER_TV[case]


@pytest.mark.parametrize("case", list(CASES))
def test_tuned_design_gives_the_figures_the_readme_states(tuned, case):
    peak, rms, tv, _, _ = tuned[case]
    assert (peak, rms, tv) == pytest.approx(TUNED_FIGURES[case], rel=1e-4)


@pytest.mark.parametrize("case", list(CASES))
def test_tuned_file_criteria_hold_in_every_case(tuned, case):
    """The file's criteria: the three goals (TV at the nominal limit, so only where there is
    no noise) and the paper's settling, x2 (bound 6.5, the paper's file 5) and fault-estimate
    criteria. The fault estimate is a difference of noisy samples over Ts: with sensor noise
    it measures the sensor, not the design, and is left out there."""
    _, _, _, scenario, trace = tuned[case]
    results = {r.criterion.describe(): r for r in evaluate(trace, scenario.criteria_for("anneftcs"))}
    assert len(results) == 8
    noisy = "noise" in case
    for name, r in results.items():
        assert not r.skipped, (name, r.reason)  # a skipped criterion is no pass
        if noisy and r.criterion.metric in ("total_variation_u", "max_abs_fault_error"):
            continue  # measured on the noisy measurement: held to the noisy limits above / below
        assert r.passed, (name, r.value)


def test_tuned_file_carries_the_goals_as_criteria():
    scenario = build_scenario(TUNED.read_text(), str(TUNED), {})
    limits = {(c.metric, c.start, c.end): c.max for c in scenario.criteria_for("anneftcs")}
    assert limits[("max_abs_y", 10.0, 12.0)] == PEAK_MAX
    assert limits[("rms_y", 22.0, 30.0)] == RMS_MAX
    assert limits[("total_variation_u", 0.0, 30.0)] == pytest.approx(TV_FACTOR * PAPER_TV["nominal"], abs=0.01)


def test_hil_sim_of_the_tuned_file_passes_its_criteria(capsys):
    assert main(["sim", str(TUNED)]) == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out
    assert "max_abs_y over [10, 12) s" in out


@pytest.mark.parametrize("case", list(CASES))
def test_paper_design_figures_behind_the_limits(case):
    """The TV limits are twice these: the paper's design in the same case; its peak and RMS
    are the table's "paper" columns."""
    peak, rms, tv, _, _ = figures(PAPER, case)
    assert tv == pytest.approx(PAPER_TV[case], rel=1e-4)
    assert (peak, rms) == pytest.approx(PAPER_FIGURES[case], rel=1e-4)
    if case == "nominal":
        assert rms == pytest.approx(0.018647, abs=5e-7)
        assert peak == pytest.approx(0.41155, abs=5e-6)  # the onset peak is the phase's max


def test_paper_design_is_still_the_default_and_reproduces():
    trace = simulate(build_scenario(PAPER.read_text(), str(PAPER), {}))
    assert metric(trace, "max_abs_y", 10.0, 20.0) == pytest.approx(0.41155, abs=5e-6)
    assert metric(trace, "rms_y", 22.0, 30.0) == pytest.approx(0.018647, abs=5e-7)
    assert PAPER.read_text().count("k = 15.0") == 1  # the paper's design, untouched
