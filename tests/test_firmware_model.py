"""Firmware-model contract: determinism, explicit state, isolation from hil and from f(t)."""

from __future__ import annotations

import ast
import math
import pickle
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model import (
    SYSTEM_21,
    Anneftcs,
    AnneftcsParams,
    Ismc,
    IsmcParams,
    ModelError,
    NominalModel,
    ParamError,
)
from firmware_model.rbf import RbfLayout, initial_weights
from firmware_model.sign import smooth_sign, true_sign
from hil.sim.simulate import simulate
from tests import custom_plant

ROOT = Path(__file__).resolve().parent.parent

TABLE = {
    "c1": 12.0,
    "c2": 36.0,
    "k": 15.0,
    "learning_rate": 0.2,
    "delta": 0.05,
    "centres": 10,
    "z_min": [-1.0, -1.0, -3.0],
    "z_max": [1.0, 1.0, 3.0],
    "sigma": 2.0,
    "seed": 7,
}


def make(**over):
    return Anneftcs(AnneftcsParams.from_table({**TABLE, **over}, 0.01, SYSTEM_21))


def run(ctrl, n=400):
    """Drive the controller with a deterministic, plant-like input sequence."""
    out = []
    for k in range(n):
        t = 0.01 * k
        out.append(ctrl.step(math.exp(-t) * math.cos(3 * t), -math.exp(-t) * math.sin(2 * t) + 0.3))
    return out


def test_two_simulations_with_the_same_seed_give_bit_identical_commands(sec52):
    a, b = simulate(sec52), simulate(sec52)
    assert a["u"].tobytes() == b["u"].tobytes()
    assert a["x1"].tobytes() == b["x1"].tobytes()


def test_restored_state_continues_bit_identically():
    ctrl = make()
    run(ctrl, 150)
    saved = ctrl.state
    first = run(ctrl, 200)
    ctrl.state = saved
    second = run(ctrl, 200)
    assert first == second
    assert any(abs(u) > 0 for u in first)


def test_state_is_immutable_snapshot():
    ctrl = make()
    run(ctrl, 10)
    saved = ctrl.state
    run(ctrl, 10)
    assert saved is not ctrl.state
    assert saved.weights != ctrl.state.weights
    with pytest.raises(AttributeError):
        saved.u2 = 1.0  # type: ignore[misc]


def test_reset_restores_seeded_initial_weights_in_0_to_0001():
    ctrl = make(seed=3)
    w0 = ctrl.state.weights
    assert len(w0) == 10 and all(0.0 <= w < 0.001 for w in w0)
    run(ctrl, 50)
    ctrl.reset()
    assert ctrl.state.weights == w0 == initial_weights(10, 3)
    assert initial_weights(10, 4) != w0


def test_different_seeds_give_different_but_reproducible_commands():
    assert run(make(seed=1), 50) == run(make(seed=1), 50)
    assert run(make(seed=1), 50) != run(make(seed=2), 50)


def test_first_step_uses_closed_loop_identity_so_s_is_zero():
    ctrl = make()
    ctrl.step(1.0, -1.0)
    assert ctrl.diagnostics.s == 0.0
    assert ctrl.diagnostics.fault_estimate == 0.0


def test_control_law_matches_eq10_on_first_step():
    ctrl = make()
    x1, x2 = 0.4, -0.2
    w = ctrl.state.weights
    phi = ctrl.params.rbf.basis((x1, x2, 0.0))
    fhat = sum(a * b for a, b in zip(w, phi))
    g = -x1 - 3 * x2 + math.exp(0.8 * x1)
    u = ctrl.step(x1, x2)
    assert u == pytest.approx(-g - 12 * x2 - fhat - 36 * x1, rel=1e-12)
    assert ctrl.diagnostics.fhat == pytest.approx(fhat, rel=1e-12)


def test_adaptation_follows_A6_and_u2_follows_eq10():
    ctrl = make()
    ctrl.step(0.5, 0.1)
    w_before, u2_before = ctrl.state.weights, ctrl.state.u2
    ctrl.step(0.52, 0.0)
    d = ctrl.diagnostics
    # z(k) = [x1, x2, d_hat(k-1)] and d_hat was still 0 after the first step
    phi = ctrl.params.rbf.basis((0.52, 0.0, 0.0))
    expected_w = [w + 0.01 * 0.2 * d.s * p for w, p in zip(w_before, phi)]
    assert list(ctrl.state.weights) == pytest.approx(expected_w, rel=1e-12)
    assert ctrl.state.u2 == pytest.approx(u2_before + 0.01 * (-12 * d.fhat - 15 * smooth_sign(d.s, 0.05)))


def test_measured_surface_uses_backward_differences():
    ctrl = make()
    ctrl.step(0.5, 0.1)
    ctrl.step(0.52, 0.0)
    d = ctrl.diagnostics
    assert d.s == pytest.approx(12 * (0.02 / 0.01) + (-0.1 / 0.01) + d.fhat + 36 * 0.52, rel=1e-12)
    assert d.fault_estimate == pytest.approx(0.02 / 0.01 - 0.05, rel=1e-12)


def test_a_step_after_a_2_period_gap_differences_over_2_ts_and_integrates_one_period():
    ctrl = make()
    ctrl.step(0.5, 0.1)
    w_before, u2_before = ctrl.state.weights, ctrl.state.u2
    ctrl.step(0.54, -0.1, periods=2)  # the sample between was lost
    d = ctrl.diagnostics
    h = 2 * 0.01
    dx1, dx2 = (0.54 - 0.5) / h, (-0.1 - 0.1) / h  # 2.0 and -10.0
    assert d.s == pytest.approx(12 * dx1 + dx2 + d.fhat + 36 * 0.54, rel=1e-12)
    assert d.s == pytest.approx(12 * 2.0 - 10.0 + d.fhat + 19.44, rel=1e-12)
    assert d.fault_estimate == pytest.approx(dx1 - 0.5 * (-0.1 + 0.1), rel=1e-12) and d.fault_estimate == pytest.approx(2.0)
    # the integrators advance one controller period (Ts), not the gap
    phi = ctrl.params.rbf.basis((0.54, -0.1, 0.0))
    expected_w = [w + 0.01 * 0.2 * d.s * p for w, p in zip(w_before, phi)]
    assert list(ctrl.state.weights) == pytest.approx(expected_w, rel=1e-12)
    assert ctrl.state.u2 == pytest.approx(u2_before + 0.01 * (-12 * d.fhat - 15 * smooth_sign(d.s, 0.05)))


@pytest.mark.parametrize("controller", ["anneftcs", "ismc"])
def test_periods_1_is_bit_identical_to_the_default_and_below_1_is_refused(controller):
    build = {
        "anneftcs": make,
        "ismc": lambda: Ismc(IsmcParams.from_table({"c1": 5.0, "c2": 6.0, "k": 3.0}, 0.01, SYSTEM_21)),
    }[controller]
    a, b = build(), build()
    for k in range(50):
        x1, x2 = 0.5 * math.cos(0.1 * k), -0.3 * math.sin(0.07 * k)
        assert a.step(x1, x2) == b.step(x1, x2, True, 1)
        assert a.diagnostics == b.diagnostics and a.state == b.state
    with pytest.raises(ValueError, match="periods = 0"):
        b.step(0.1, 0.1, periods=0)


def test_ismc_ignores_a_gap_its_integral_advances_one_period():
    a, b = (Ismc(IsmcParams.from_table({"c1": 5.0, "c2": 6.0, "k": 3.0}, 0.01, SYSTEM_21)) for _ in range(2))
    a.step(0.5, 0.1)
    b.step(0.5, 0.1)
    assert a.step(0.4, 0.0, periods=2) == b.step(0.4, 0.0) and a.state == b.state


def test_frozen_adaptation_keeps_weights_and_integrator():
    ctrl = make()
    run(ctrl, 20)
    before = ctrl.state
    ctrl.step(0.3, 0.2, adapt=False)
    assert ctrl.state.weights == before.weights and ctrl.state.u2 == before.u2


def test_restart_history_avoids_derivative_kick():
    ctrl = make()
    run(ctrl, 20)
    ctrl.restart_history()
    ctrl.step(5.0, -5.0)  # a far jump, as after a gap in the data
    assert ctrl.diagnostics.s == pytest.approx(12 * ctrl.state.d_hat + ctrl.diagnostics.u2)


def test_weight_projection_keeps_norm_within_bound():
    ctrl = make(weight_bound=0.01, learning_rate=50.0)
    run(ctrl, 300)
    assert math.sqrt(sum(w * w for w in ctrl.state.weights)) <= 0.01 * (1 + 1e-12)


def test_command_saturation_limits_u_and_flags_it():
    ctrl = make(u_max=2.0)
    u = ctrl.step(1.0, -1.0)
    assert u == -2.0 and ctrl.diagnostics.saturated


def test_rbf_centres_are_evenly_spaced_on_the_unit_box_diagonal():
    layout = RbfLayout.evenly_spaced((-1, -1, -3), (1, 1, 3), 10, 2.0)
    assert layout.centres[0] == (0.0, 0.0, 0.0) and layout.centres[-1] == (1.0, 1.0, 1.0)
    assert layout.centres[3][0] == pytest.approx(1 / 3)
    phi = layout.basis((1.0, 1.0, 3.0))
    assert phi[-1] == 1.0 and phi[0] == pytest.approx(math.exp(-3 / 4))


def test_sign_functions_match_eq11_and_eq24():
    assert [true_sign(v) for v in (-2.0, 0.0, 3.0)] == [-1.0, 0.0, 1.0]
    assert smooth_sign(0.05, 0.05) == 0.5 and smooth_sign(-0.15, 0.05) == pytest.approx(-0.75)


def test_ismc_matches_eq19_and_eq20():
    ctrl = Ismc(IsmcParams.from_table({"c1": 5.0, "c2": 6.0, "k": 3.0}, 0.01, SYSTEM_21))
    ctrl.step(1.0, -1.0)
    assert ctrl.diagnostics.s == 4.0
    u = ctrl.step(0.9, -1.2)
    eta = 0.01 * 1.0
    assert ctrl.diagnostics.s == pytest.approx(-1.2 + 5 * 0.9 + 6 * eta)
    g = -0.9 - 3 * -1.2 + math.exp(0.8 * 0.9)
    assert u == pytest.approx(-(g + 5 * -1.2 + 6 * 0.9 + 3.0))


BUILD = {
    "anneftcs": lambda model: Anneftcs(AnneftcsParams.from_table(TABLE, 0.01, model)),
    "ismc": lambda model: Ismc(IsmcParams.from_table({"c1": 5.0, "c2": 6.0, "k": 3.0}, 0.01, model)),
}
BAD_MODELS = {  # at x = (0.25, -1.0): the function to blame and the whole message
    "Q-is-zero": (
        custom_plant.MODEL_Q_ZERO,
        "Q",
        "model 'custom_q_zero': Q(0.25, -1.0) = 0.0: the input gain must be non-zero",
    ),
    "G-raises": (
        custom_plant.MODEL_G_RAISES,
        "G",
        "model 'custom_g_raises': G(0.25, -1.0) raised RuntimeError: drift table not loaded",
    ),
    "G-is-nan": (
        NominalModel("m", custom_plant.G_nan, custom_plant.Q),
        "G",
        "model 'm': G(0.25, -1.0) = nan: the drift must be a finite number",
    ),
    "Q-is-inf": (
        NominalModel("m", custom_plant.G, lambda x1, x2: math.inf),
        "Q",
        "model 'm': Q(0.25, -1.0) = inf: the input gain must be a finite number",
    ),
    "G-is-not-a-number": (
        NominalModel("m", lambda x1, x2: "0", custom_plant.Q),
        "G",
        "model 'm': G(0.25, -1.0) = '0': the drift must be a finite number",
    ),
}


@pytest.mark.parametrize("controller", list(BUILD))
@pytest.mark.parametrize("bad", list(BAD_MODELS))
def test_unusable_nominal_model_raises_model_error_naming_model_function_and_state(controller, bad):
    model, function, message = BAD_MODELS[bad]
    with pytest.raises(ModelError) as exc:
        BUILD[controller](model).step(0.25, -1.0)
    assert str(exc.value) == message
    assert isinstance(exc.value, ValueError)  # callers that catch ValueError keep working
    assert str(pickle.loads(pickle.dumps(exc.value))) == message  # crosses process boundaries
    assert (exc.value.model, exc.value.function, exc.value.x1, exc.value.x2) == (
        model.name,
        function,
        0.25,
        -1.0,
    )


@pytest.mark.parametrize("controller", list(BUILD))
def test_model_error_leaves_the_controller_as_it_was(controller):
    """Q vanishes for |x1| < 0.5: the failed step changes nothing, the next good one continues."""
    ctrl, untouched = (
        BUILD[controller](custom_plant.MODEL_Q_ZERO),
        BUILD[controller](custom_plant.MODEL_Q_ZERO),
    )
    assert ctrl.step(0.75, -1.0) == untouched.step(0.75, -1.0)
    before, diagnostics = ctrl.state, ctrl.diagnostics
    with pytest.raises(ModelError):
        ctrl.step(0.25, -1.0)
    assert ctrl.state == before and ctrl.diagnostics == diagnostics
    assert ctrl.step(0.7, -0.9) == untouched.step(0.7, -0.9)


@pytest.mark.parametrize(
    "key,value", [("sigma", 0.0), ("centres", 0), ("c1", -1.0), ("z_min", [0, 0]), ("sign", "sgn")]
)
def test_bad_parameter_is_refused_naming_the_key(key, value):
    with pytest.raises(ParamError) as exc:
        make(**{key: value})
    assert exc.value.key == key and key in str(exc.value)


def test_firmware_model_never_imports_hil_nor_does_io():
    banned_modules = {"hil", "time", "os", "socket", "can", "io", "sys", "numpy"}
    for path in (ROOT / "firmware_model").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in ("open", "print", "input"), f"{path.name} calls {node.func.id}"
                continue
            else:
                continue
            for n in names:
                assert n.split(".")[0] not in banned_modules, f"{path.name} imports {n}"


def test_controller_never_sees_true_fault_step_signature():
    import inspect

    for cls in (Anneftcs, Ismc):
        assert list(inspect.signature(cls.step).parameters) == ["self", "x1", "x2", "adapt", "periods"]


def test_params_are_separate_from_state():
    ctrl = make()
    params = ctrl.params
    run(ctrl, 30)
    assert ctrl.params is params
    assert replace(params) == params


@given(st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3))
@settings(max_examples=300, deadline=None)
def test_unrolled_3d_basis_gives_the_same_bits_as_the_general_loop(z):
    layout = RbfLayout.evenly_spaced((-1, -1, -3), (1, 1, 3), 10, 2.0)
    zs = layout.scale(z)
    general = []
    for centre, inv_s2 in zip(layout.centres, layout.inv_sigma2):
        d2 = 0.0
        for a, c in zip(zs, centre):
            d2 += (a - c) * (a - c)
        general.append(math.exp(-d2 * inv_s2))
    assert layout.basis(z) == general
