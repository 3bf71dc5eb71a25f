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
    assert not [r.criterion.describe() for r in results if r.skipped]  # a skipped criterion is no pass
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
    results = evaluate(coded, sec52.criteria_for("anneftcs"))
    assert len(results) == 6 and not any(r.skipped for r in results)
    assert all(r.passed for r in results)
    assert not np.array_equal(coded["u"], anneftcs_52["u"])  # quantisation is really applied


# Regression pins. The thresholds above are the paper's, and the model beats them by far (max |y|
# over [8, 10) 1.1e-4 against 0.05), so a controller ten times worse would still pass them. The
# pins below hold the figures this code gives today, those docs/results.md and the README quote.
#
# Tolerance: the simulation is deterministic (bit-identical run to run on one machine), so any
# tolerance is only room for other platforms: a libm exp() or a numpy reduction off by one ulp,
# amplified over 2000-3000 steps of a loop that switches (the true-sign ISMC chatters every
# step). REL = 1e-4 leaves that room and no more: a real change moves these figures by percent
# (k 15 -> 14 moves max |y| over [18, 20) by 26 %; k halved: see docs/development.md).
REL = 1e-4

#: Sec. 5.2, ANNEFTCS: (metric, start, end) -> measured value; docs/results.md and the README's
#: tour print the phase rows and the last-2-s column, the criteria lines the rest.
PINS_52 = {
    # the paper's criteria windows (configs/paper_sec5_2.toml), measured
    ("max_abs_y", 8.0, 10.0): 1.0760394e-04,  # paper: <= 0.05
    ("max_abs_y", 18.0, 20.0): 0.018252407,  # docs: 0.018
    ("max_abs_y", 28.0, 30.0): 0.022575305,  # docs: 0.023
    ("rms_y", 22.0, 30.0): 0.018646608,  # paper: <= 0.08; docs (tuned-design table): 0.01865
    ("max_abs_x2", 0.0, 30.0): 3.1871463,  # paper: <= 5
    ("max_abs_fault_error", 18.0, 20.0): 4.1333339e-09,  # paper: <= 0.1
    ("total_variation_u", 0.0, 30.0): 268.08957,  # docs (tuned design): 268.09
    # the phase table (docs/results.md, README's `hil sim paper_sec5_2`)
    ("max_abs_y", 0.0, 10.0): 1.0,  # x1(0) = 1
    ("max_abs_y", 10.0, 20.0): 0.41154927,  # 0.412 / 0.41155
    ("max_abs_y", 20.0, 30.0): 0.35720495,  # 0.357 / 0.35720
    ("rms_y", 0.0, 10.0): 0.13696116,  # 0.137 / 0.13696
    ("rms_y", 10.0, 20.0): 0.11829277,  # 0.118 / 0.11829
    ("rms_y", 20.0, 30.0): 0.10072996,  # 0.101 / 0.10073
    ("rms_fault_error", 0.0, 10.0): 3.9930590e-05,  # 0.00004
    ("rms_fault_error", 10.0, 20.0): 0.062191519,  # 0.062 / 0.06219
    ("rms_fault_error", 20.0, 30.0): 0.062231212,  # 0.062 / 0.06223
    ("total_variation_u", 0.0, 10.0): 120.60106,  # 120.60
    ("total_variation_u", 10.0, 20.0): 43.081099,  # 43.08
    ("total_variation_u", 20.0, 30.0): 104.28872,  # 104.29
}

#: Sec. 5.1 (docs/results.md): (controller, metric, start, end) -> measured value.
PINS_51 = {
    ("ismc", "max_abs_y", 10.0, 12.0): 4.7380004e-04,  # docs: 0.0005 over 10-12 s
    ("ismc", "rms_y", 12.0, 20.0): 0.24467513,  # docs: 0.245 over 12-20 s
    ("anneftcs", "rms_y", 12.0, 20.0): 0.020063880,  # docs: 0.020
    ("anneftcs", "total_variation_u", 0.0, 20.0): 127.49989,  # docs: 127.5 (the whole run)
    ("ismc", "total_variation_u", 0.0, 20.0): 3791.7208,  # docs: 3792, true sign
}

#: The ratios the docs and issue 16 quote, pinned as measured (the paper's 5x and 10x above).
RATIO_RMS_51 = 12.194  # ISMC / ANNEFTCS RMS y over [12, 20): docs "12x lower"
RATIO_TV_51 = 29.739  # true-sign ISMC / ANNEFTCS TV(u) over [0, 20): docs "30x less chattering"
RATIO_TV_SIGN = 155.69  # true-sign / smooth-sign ISMC TV(u) over [0, 20)
TV_SMOOTH_ISMC = 24.353767


@pytest.mark.parametrize(("name", "start", "end"), list(PINS_52))
def test_sec52_anneftcs_figure_is_pinned(anneftcs_52, name, start, end):
    assert metric(anneftcs_52, name, start, end) == pytest.approx(PINS_52[name, start, end], rel=REL)


@pytest.mark.parametrize(("controller", "name", "start", "end"), list(PINS_51))
def test_sec51_figure_is_pinned(runs_51, controller, name, start, end):
    measured = metric(runs_51[controller], name, start, end)
    assert measured == pytest.approx(PINS_51[controller, name, start, end], rel=REL)


def test_sec51_ratios_are_pinned(runs_51, sec51):
    from dataclasses import replace

    ann, ismc = runs_51["anneftcs"], runs_51["ismc"]
    rms = metric(ismc, "rms_y", 12.0, 20.0) / metric(ann, "rms_y", 12.0, 20.0)
    tv_true = metric(ismc, "total_variation_u", 0.0, 20.0)
    tv = tv_true / metric(ann, "total_variation_u", 0.0, 20.0)
    smooth = replace(sec51, controller_tables={"ismc": {**sec51.controller_tables["ismc"], "sign": "smooth"}})
    tv_smooth = metric(simulate(smooth, "ismc"), "total_variation_u", 0.0, 20.0)
    assert tv_smooth == pytest.approx(TV_SMOOTH_ISMC, rel=REL)
    # the ratios are printed to 3-5 digits: held to that, not to REL
    assert rms == pytest.approx(RATIO_RMS_51, rel=1e-3)
    assert tv == pytest.approx(RATIO_TV_51, rel=1e-3)
    assert tv_true / tv_smooth == pytest.approx(RATIO_TV_SIGN, rel=1e-3)
