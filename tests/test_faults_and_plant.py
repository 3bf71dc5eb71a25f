"""Fault profiles, RK4 plant and zero-order hold."""

from __future__ import annotations

import math

import pytest

from firmware_model import SYSTEM_17, NominalModel
from hil.scenario.faults import paper_eq18, paper_eq22, profile_from_table
from hil.sim.plant import PlantSimulator


def test_paper_eq22_profile_values_and_phases():
    f = paper_eq22()
    assert [f(t) for t in (0.0, 9.99, 10.0, 19.99)] == [0.0, 0.0, 2.0, 2.0]
    assert f(22.5) == pytest.approx(1.0)
    assert f(27.5) == pytest.approx(-1.0)
    assert f.phases(30.0) == [(0.0, 10.0), (10.0, 20.0), (20.0, 30.0)]


def test_paper_eq18_profile_values_and_phases():
    f = paper_eq18()
    assert f(5.9) == 0.0 and f(6.0) == 0.5 and f(14.0) == pytest.approx(1.0)
    assert f.phases(20.0) == [(0.0, 6.0), (6.0, 12.0), (12.0, 20.0)]


def test_composed_pieces_sum_over_their_windows():
    f = profile_from_table(
        {
            "pieces": [
                {"kind": "step", "start": 1.0, "value": 0.5},
                {"kind": "ramp", "start": 2.0, "end": 4.0, "slope": 1.0, "offset": 0.1},
                {"kind": "sine", "start": 3.0, "end": 5.0, "amplitude": 2.0, "period": 4.0},
            ]
        }
    )
    assert f(0.5) == 0.0
    assert f(1.5) == 0.5
    assert f(2.5) == pytest.approx(0.5 + 0.1 + 0.5)
    assert f(4.0) == pytest.approx(0.5 + 2.0 * math.sin(math.pi / 2))
    assert f(100.0) == 0.5
    assert f.phases(6.0) == [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6)]


def test_rk4_matches_closed_form_of_a_linear_plant():
    # x1' = x2, x2' = -x1 + u with u = 0: harmonic oscillator, x1 = cos t
    model = NominalModel("osc", lambda a, b: -a, lambda a, b: 1.0)
    plant = PlantSimulator(model, lambda t: 0.0, (1.0, 0.0), 0.01, substeps=10)
    for _ in range(314):
        plant.advance(0.0)
    assert plant.x1 == pytest.approx(math.cos(3.14), abs=1e-10)
    assert plant.x2 == pytest.approx(-math.sin(3.14), abs=1e-10)


def test_command_is_held_and_fault_enters_first_equation():
    model = NominalModel("int", lambda a, b: 0.0, lambda a, b: 2.0)
    plant = PlantSimulator(model, lambda t: 3.0, (0.0, 0.0), 0.1, substeps=4)
    plant.advance(1.0)  # x2' = 2, x1' = x2 + 3
    assert plant.x2 == pytest.approx(0.2)
    assert plant.x1 == pytest.approx(0.5 * 2.0 * 0.01 + 0.3)
    assert plant.k == 1 and plant.t == pytest.approx(0.1)


def test_system17_plant_is_deterministic_to_the_bit():
    def go():
        p = PlantSimulator(SYSTEM_17, paper_eq18(), (1.0, -1.0), 0.01)
        for k in range(300):
            p.advance(-p.x1 - math.exp(p.x1) + math.sin(k * 0.01))
        return p.x1, p.x2

    assert go() == go()


def test_diverging_plant_raises_clear_error_with_time():
    from hil.sim.plant import PlantDiverged

    p = PlantSimulator(SYSTEM_17, paper_eq18(), (1.0, -1.0), 0.01)
    # e^x1 of system (17) overflows first: that is divergence, named, not a model mistake
    with pytest.raises(PlantDiverged, match=r"diverged at t = \d.*G\(.*raised OverflowError"):
        for _ in range(5000):
            p.advance(50.0)


@pytest.mark.parametrize(
    "g,q,message",
    [
        ("G_raises", "Q", "G(1.0, -1.0) raised RuntimeError: drift table not loaded"),
        ("G_nan", "Q", "G(1.0, -1.0) = nan: the drift must be a finite number"),
    ],
)
def test_plant_model_that_raises_or_is_not_finite_names_function_and_state(g, q, message):
    from hil.sim.plant import PlantModelError
    from tests import custom_plant

    model = NominalModel("custom", getattr(custom_plant, g), getattr(custom_plant, q))
    p = PlantSimulator(model, lambda t: 0.0, (1.0, -1.0), 0.01)
    with pytest.raises(PlantModelError) as exc:
        p.advance(0.0)
    assert str(exc.value) == f"plant at t = 0.00 s: model 'custom': {message}"


def test_plant_input_gain_of_zero_is_no_error():
    """The plant only multiplies by Q; only the controllers divide by it."""
    from tests import custom_plant

    model = NominalModel("custom", custom_plant.G, custom_plant.Q_zero_near_origin)
    p = PlantSimulator(model, lambda t: 0.0, (0.25, 0.0), 0.01)
    p.advance(1.0)
    assert p.k == 1 and math.isfinite(p.x1) and math.isfinite(p.x2)


@pytest.mark.parametrize(
    "plant_table",
    [
        'model = "tests.custom_plant:MODEL"',
        'model = "tests.custom_plant:make_model"',
        'g = "tests.custom_plant:G"\nq = "tests.custom_plant:Q"',
    ],
)
def test_user_model_named_by_import_path_drives_plant_and_controller(tmp_path, plant_table):
    from hil.scenario.config import load_scenario
    from hil.scenario.criteria import metric
    from hil.sim.simulate import simulate
    from tests.conftest import CONFIGS

    text = (CONFIGS / "paper_sec5_2.toml").read_text().replace('model = "system21"', plant_table)
    path = tmp_path / "custom.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.model.G(1.0, 1.0) == -6.0 and sc.model.Q(0.0, 0.0) == 2.0
    tr = simulate(sc)
    assert metric(tr, "max_abs_y", 28.0, 30.0) <= 0.05
    # Q = 2 halves the command needed: u is the system-21-like law divided by Q
    assert abs(tr["u"][0]) < 30.0
