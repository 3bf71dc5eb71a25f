"""The paper's Sec. 5 results, reproduced by the offline closed loop."""

from __future__ import annotations

import pytest

from hil.scenario.criteria import evaluate, metric
from hil.sim.simulate import simulate


@pytest.fixture(scope="module")
def anneftcs_52(sec52):
    return simulate(sec52, "anneftcs")


@pytest.fixture(scope="module")
def runs_51(sec51):
    return {name: simulate(sec51, name) for name in ("anneftcs", "ismc")}


@pytest.mark.parametrize("phase_end", [10.0, 20.0, 30.0])
def test_sec52_anneftcs_output_settles_within_005_in_last_2s_of_each_phase(anneftcs_52, phase_end):
    assert metric(anneftcs_52, "max_abs_y", phase_end - 2.0, phase_end) <= 0.05


def test_sec52_anneftcs_rms_output_under_sinusoidal_fault_is_below_008(anneftcs_52):
    assert metric(anneftcs_52, "rms_y", 22.0, 30.0) <= 0.08


def test_sec52_anneftcs_keeps_x2_within_5_for_the_whole_run(anneftcs_52):
    assert metric(anneftcs_52, "max_abs_x2", 0.0, 30.0) <= 5.0


def test_sec52_anneftcs_fault_estimate_within_01_of_true_fault_at_end_of_constant_phase(anneftcs_52):
    assert metric(anneftcs_52, "max_abs_fault_error", 18.0, 20.0) <= 0.1


def test_sec52_run_has_one_sample_per_period(anneftcs_52, sec52):
    assert len(anneftcs_52) == 3000
    assert anneftcs_52["t"][-1] == pytest.approx(29.99)


def test_sec52_config_criteria_all_pass(anneftcs_52, sec52):
    results = evaluate(anneftcs_52, sec52.criteria_for("anneftcs"))
    assert len(results) == 6
    assert all(r.passed for r in results), [(r.criterion.describe(), r.value) for r in results]


def test_sec51_ismc_rejects_constant_fault(runs_51):
    assert metric(runs_51["ismc"], "max_abs_y", 10.0, 12.0) <= 0.02


def test_sec51_ismc_does_not_reject_sinusoidal_fault(runs_51):
    assert metric(runs_51["ismc"], "rms_y", 12.0, 20.0) >= 0.15


def test_sec51_anneftcs_rms_under_sinusoidal_fault_is_5x_lower_than_ismc(runs_51):
    ann = metric(runs_51["anneftcs"], "rms_y", 12.0, 20.0)
    ismc = metric(runs_51["ismc"], "rms_y", 12.0, 20.0)
    assert ann * 5.0 <= ismc


def test_sec51_anneftcs_command_total_variation_is_10x_lower_than_true_sign_ismc(runs_51, sec51):
    assert sec51.controller_tables["ismc"]["sign"] == "true"
    ann = metric(runs_51["anneftcs"], "total_variation_u", 0.0, 20.0)
    ismc = metric(runs_51["ismc"], "total_variation_u", 0.0, 20.0)
    assert ann * 10.0 <= ismc


def test_ismc_with_smooth_sign_chatters_far_less_than_with_true_sign(sec51):
    from dataclasses import replace

    smooth = replace(sec51, controller_tables={"ismc": {**sec51.controller_tables["ismc"], "sign": "smooth"}})
    tv_smooth = metric(simulate(smooth, "ismc"), "total_variation_u", 0.0, 20.0)
    tv_true = metric(simulate(sec51, "ismc"), "total_variation_u", 0.0, 20.0)
    assert tv_smooth * 10.0 <= tv_true


def test_sec52_with_codec_in_the_loop_stays_within_1e2_of_plain_simulation(anneftcs_52, sec52):
    import numpy as np

    coded = simulate(sec52, "anneftcs", codec=True)
    assert np.max(np.abs(coded["x1"] - anneftcs_52["x1"])) <= 1e-2
    assert all(r.passed for r in evaluate(coded, sec52.criteria_for("anneftcs")))
    assert not np.array_equal(coded["u"], anneftcs_52["u"])  # quantisation is really applied
