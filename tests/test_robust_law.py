"""Beyond the paper (issue 11, item 3): leakage in the weight law and anti-windup of u2.

Both options default to off, and off means the paper's law to the bit; on, they are held to
the numbers that motivated them (the constant-fault offset of Sec. 5.2, windup under u_max).
"""

from __future__ import annotations

import hashlib
import math
import struct
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_model import SYSTEM_21, Anneftcs, AnneftcsParams, AnneftcsState, ParamError
from hil.scenario.config import Scenario, scenario_from_dict
from hil.scenario.criteria import evaluate
from hil.sim.plant import PlantDiverged
from hil.sim.simulate import simulate
from hil.trace import Trace

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"

# The [controller.anneftcs] table of configs/paper_sec5_2.toml, written out so that the
# bit-identity hashes below depend on nothing but firmware_model.
PAPER = {
    "c1": 12.0,
    "c2": 36.0,
    "k": 15.0,
    "learning_rate": 0.2,
    "delta": 0.05,
    "centres": 10,
    "z_min": [-1.0, -1.0, -3.0],
    "z_max": [1.0, 1.0, 3.0],
    "sigma": 2.0,
    "seed": 1,
    "u_max": 100.0,
}
SIGMA_ON = {"leakage": "sigma", "leakage_gain": 2.0}

# sha256 of loop_hash() for these tables, computed with firmware_model of commit 50c2274
# (before the options existed). u_max = 15 saturates 37 samples, so the saturated branch,
# where anti-windup would act, is covered too.
BASE_HASHES = [
    ({}, "55d0659e34e1d09d08255fdb1027302950f1764b8198287d0eb234e6459615d3"),
    ({"u_max": 15.0}, "7bb750315dfe1a5eac312e6b8dc9bb6e3e2c33d19ca75a15466946ceac6f0361"),
    (
        {"u_max": 15.0, "weight_bound": 0.5},
        "f139125346b2b474f5ccfcbae9d1ab0efa313a49c4cb7855878bc1782ed42e07",
    ),
    ({"sign": "true", "u_max": 20.0}, "b1688eae5a86be2c0901c945cb3f944a50b7e05dcc651970537ae428c7f76581"),
]
OFF = {"leakage": "none", "leakage_gain": 0.0, "anti_windup": "none", "anti_windup_time": 0.1}


def fault22(t: float) -> float:
    """Eq. (22)."""
    if t < 10.0:
        return 0.0
    if t < 20.0:
        return 2.0
    return math.sin((t - 20.0) * 2.0 * math.pi / 10.0)


def loop_hash(table: dict[str, Any], n: int = 3000, ts: float = 0.01, sub: int = 10) -> str:
    """Close the loop on system (21) with fault (22) (Euler, ``sub`` steps per Ts: the plant
    is this test's own, so that others' work on hil.sim.plant cannot move the hash) and hash
    every step's command and diagnostics and the final state."""
    ctrl = Anneftcs(AnneftcsParams.from_table(table, ts, SYSTEM_21))
    x1, x2, h = 1.0, -1.0, hashlib.sha256()
    dt = ts / sub
    for k in range(n):
        u = ctrl.step(x1, x2)
        d = ctrl.diagnostics
        h.update(struct.pack("<6d?", u, d.s, d.fhat, d.fault_estimate, d.u1, d.u2, d.saturated))
        for j in range(sub):
            f = fault22(k * ts + j * dt)
            x1, x2 = x1 + dt * (x2 + f), x2 + dt * (-x1 - 3.0 * x2 + math.exp(0.8 * x1) + u)
    st = ctrl.state
    h.update(struct.pack(f"<{len(st.weights) + 1}d", *st.weights, st.u2))
    return h.hexdigest()


def sec52(duration: float | None = None, **anneftcs: Any) -> Scenario:
    """configs/paper_sec5_2.toml with keys of [controller.anneftcs] set (or added)."""
    doc = tomllib.loads(SEC52.read_text(encoding="utf-8"))
    doc["controller"]["anneftcs"].update(anneftcs)
    if duration is not None:
        doc["run"]["duration"] = duration
    return scenario_from_dict(SEC52, doc)


def window(tr: Trace, name: str, a: float, b: float) -> np.ndarray:
    t = tr["t"]
    return tr[name][(t >= a - 1e-9) & (t < b - 1e-9)]


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v * v)))


def settle_time(tr: Trace, start: float, end: float, tol: float = 0.02) -> float:
    """Seconds from ``start`` until |y| stays below ``tol`` up to ``end``."""
    t, y = tr["t"], tr["x1"]
    late = np.nonzero((t >= start) & (t < end) & (np.abs(y) >= tol))[0]
    return float(t[late[-1]] + 0.01 - start) if len(late) else 0.0


# --- off = the paper's law, to the bit -------------------------------------------------


@pytest.mark.parametrize(("over", "digest"), BASE_HASHES)
def test_default_options_are_bit_identical_to_the_unmodified_law(over, digest):
    assert loop_hash({**PAPER, **over}) == digest
    assert loop_hash({**PAPER, **over, **OFF}) == digest  # the defaults spelt out: the same


def test_default_options_leave_a_hil_sim_trace_unchanged():
    plain = simulate(sec52())
    spelt = simulate(sec52(**OFF))
    for name in ("u", "x1", "x2", "s", "fhat", "u2"):
        assert plain[name].tobytes() == spelt[name].tobytes()


# --- the constant-fault offset and sigma-modification -----------------------------------


@pytest.fixture(scope="module")
def paper_trace() -> Trace:
    return simulate(sec52())


@pytest.fixture(scope="module")
def sigma_trace() -> Trace:
    return simulate(sec52(**SIGMA_ON))


def test_the_paper_law_leaves_an_offset_under_the_constant_fault(paper_trace):
    """Issue 11's measurement: fhat stays near 0.55 while f' = 0, and y sits where eq. (14)
    puts it with y', y'' ~ 0: c2 y = s + f' - fhat, i.e. (s - fhat) / c2 (s ~ -0.04 here)."""
    y = window(paper_trace, "x1", 18.0, 20.0)
    fhat = window(paper_trace, "fhat", 18.0, 20.0)
    s = window(paper_trace, "s", 18.0, 20.0)
    assert -0.018 < y.mean() < -0.016  # measured -0.01687
    assert 0.5 < fhat.mean() < 0.6  # measured 0.55
    assert y.mean() == pytest.approx((s.mean() - fhat.mean()) / 36.0, rel=0.03)


def test_sigma_modification_removes_the_offset_and_keeps_the_criteria(sigma_trace, paper_trace):
    y = window(sigma_trace, "x1", 18.0, 20.0)
    assert abs(y.mean()) <= 0.002  # measured 6e-5 (paper law: -0.0169)
    assert abs(window(sigma_trace, "fhat", 18.0, 20.0)).max() < 0.01  # fhat back to f' = 0
    results = evaluate(sigma_trace, sec52(**SIGMA_ON).criteria_for("anneftcs"))
    assert len(results) == 6
    assert all(r.passed and not r.skipped for r in results), [r.message() for r in results]
    # The time-varying fault is rejected no worse than by the paper's law, phase by phase
    # (measured: max |y| 0.320 / 0.327 vs 0.412 / 0.357, RMS y 0.092 / 0.088 vs 0.118 / 0.101).
    for a, b in ((10.0, 20.0), (20.0, 30.0), (22.0, 30.0), (28.0, 30.0)):
        on, off = window(sigma_trace, "x1", a, b), window(paper_trace, "x1", a, b)
        assert abs(on).max() <= abs(off).max()
        assert rms(on) <= rms(off)
    assert rms(window(sigma_trace, "x1", 22.0, 30.0)) < 0.012  # measured 0.0113 (paper: 0.0186)


def test_e_modification_leaks_with_s_and_so_cannot_be_relied_on_for_the_offset():
    """Narendra & Annaswamy's leak is nu |s| W: with s -> 0 it vanishes where the offset is."""
    means = [
        window(simulate(sec52(leakage="e", leakage_gain=nu)), "x1", 18.0, 20.0).mean()
        for nu in (0.5, 1.0, 3.0)
    ]
    assert all(abs(m) > 0.005 for m in means), means  # measured +0.0107, +0.0085, -0.0123


def _one_step_setup(**over: Any) -> tuple[Anneftcs, tuple[float, ...]]:
    ctrl = Anneftcs(AnneftcsParams.from_table({**PAPER, **over}, 0.01, SYSTEM_21))
    w0 = tuple(0.1 * (i + 1) - 0.3 for i in range(10))
    ctrl.state = AnneftcsState(w0, u2=-0.4, d_hat=0.2, prev_x1=0.10, prev_x2=-0.20)
    return ctrl, w0


def _hand_phi(x1: float, x2: float, d: float) -> list[float]:
    """Eq. (4) on the scaled input of Sec. 5.2.1: centres i/9 on the unit diagonal, sigma 2."""
    zs = ((x1 + 1.0) / 2.0, (x2 + 1.0) / 2.0, (d + 3.0) / 6.0)
    return [math.exp(-sum((a - i / 9.0) ** 2 for a in zs) / 4.0) for i in range(10)]


def test_sigma_leak_one_step_by_hand():
    ctrl, w0 = _one_step_setup(leakage="sigma", leakage_gain=2.0)
    x1, x2 = 0.11, -0.25
    ctrl.step(x1, x2)
    phi = _hand_phi(x1, x2, 0.2)
    fhat = sum(w * p for w, p in zip(w0, phi))
    s = 12.0 * (x1 - 0.10) / 0.01 + (x2 + 0.20) / 0.01 + fhat + 36.0 * x1
    assert ctrl.diagnostics.s == pytest.approx(s, rel=1e-12)
    # W(k+1) = W + Ts (1/gamma)(s phi - sigma W): here 0.01 * 0.2 * (s phi - 2 W).
    want = [w + 0.01 * 0.2 * (s * p - 2.0 * w) for w, p in zip(w0, phi)]
    assert ctrl.state.weights == pytest.approx(want, rel=1e-12, abs=1e-15)
    # e.g. the first weight, -0.2: s = 2.9686..., phi_0 = 0.7758... -> -0.2 + 0.002 (2.303 + 0.4)
    assert ctrl.state.weights[0] == pytest.approx(-0.2 + 0.002 * (s * phi[0] + 0.4), rel=1e-12)
    plain, _ = _one_step_setup()
    plain.step(x1, x2)
    # The leak's whole effect is -Ts (1/gamma) sigma W = -0.004 W per weight.
    for a, b, w in zip(ctrl.state.weights, plain.state.weights, w0):
        assert a - b == pytest.approx(-0.004 * w, abs=1e-15)


def test_e_leak_one_step_by_hand_and_its_factor_is_held_at_zero():
    ctrl, w0 = _one_step_setup(leakage="e", leakage_gain=1.5)
    x1, x2 = 0.11, -0.25
    ctrl.step(x1, x2)
    s = ctrl.diagnostics.s
    phi = _hand_phi(x1, x2, 0.2)
    want = [w + 0.01 * 0.2 * (s * p - 1.5 * abs(s) * w) for w, p in zip(w0, phi)]
    assert ctrl.state.weights == pytest.approx(want, rel=1e-12, abs=1e-15)
    # A huge |s| would make 1 - Ts (1/gamma) nu |s| negative: the factor stops at 0 (W is
    # replaced by the gradient step, never sign-flipped).
    big, w0 = _one_step_setup(leakage="e", leakage_gain=100.0)
    big.step(0.5, 3.0)  # s ~ 900: Ts (1/gamma) nu |s| ~ 1800
    s = big.diagnostics.s
    assert 0.002 * 100.0 * abs(s) > 1.0
    phi = _hand_phi(0.5, 3.0, 0.2)
    assert big.state.weights == pytest.approx([0.002 * s * p for p in phi], rel=1e-12)


# --- anti-windup ------------------------------------------------------------------------


def test_without_anti_windup_u2_winds_up_and_the_loop_is_lost_at_u_max_12():
    tr = simulate(sec52(duration=17.0, u_max=12.0))  # to just before the plant overflows
    assert abs(window(tr, "u2", 10.0, 17.0)).max() > 400.0  # measured 415 (|v| needed: 28)
    with pytest.raises(PlantDiverged, match=r"diverged at t = 17\.76 s"):
        simulate(sec52(u_max=12.0))


@pytest.mark.parametrize(
    ("mode", "u2_bound", "settle"), [("conditional", 52.0, 5.0), ("back_calculation", 52.0, 5.0)]
)
def test_anti_windup_bounds_u2_at_u_max_12(mode, u2_bound, settle):
    sc = sec52(u_max=12.0, anti_windup=mode)
    tr = simulate(sc)
    assert abs(tr["u2"]).max() <= u2_bound  # measured 51.9 (conditional), 51.9 (Tt = 0.1 s)
    assert settle_time(tr, 10.0, 20.0) <= settle  # measured 4.93 s, 4.87 s
    results = evaluate(tr, sc.criteria_for("anneftcs"))
    assert results and all(r.passed and not r.skipped for r in results)


def test_anti_windup_recovers_faster_at_u_max_13():
    """Without: 149 saturated samples and |y| < 0.02 only 9.13 s after the fault step."""
    none = simulate(sec52(u_max=13.0))
    assert settle_time(none, 10.0, 20.0) > 9.0
    assert abs(none["u2"]).max() > 55.0  # measured 55.6
    for mode in ("conditional", "back_calculation"):
        tr = simulate(sec52(u_max=13.0, anti_windup=mode))
        assert settle_time(tr, 10.0, 20.0) < 4.0  # measured 3.81 s, 3.78 s
        assert abs(tr["u2"]).max() < 47.0  # measured 46.4, 46.0
        assert abs(window(tr, "x1", 10.0, 20.0)).max() < 0.6  # measured 0.571, 0.560 (none: 0.750)


def _saturated_step(**over: Any) -> tuple[Anneftcs, float, float, float]:
    """One step whose unsaturated command is far below -u_max, with s > 0 (du2 < 0)."""
    ctrl = Anneftcs(AnneftcsParams.from_table({**PAPER, "u_max": 5.0, **over}, 0.01, SYSTEM_21))
    ctrl.state = AnneftcsState(ctrl.state.weights, u2=-3.0, d_hat=0.0, prev_x1=0.49, prev_x2=0.5)
    u = ctrl.step(0.5, 0.5)
    d = ctrl.diagnostics
    du2 = -12.0 * d.fhat - 15.0 * d.s / (abs(d.s) + 0.05)
    return ctrl, u, d.u1 + d.u2, du2


def test_conditional_integration_holds_u2_only_when_it_would_wind_further():
    ctrl, u, v, du2 = _saturated_step(anti_windup="conditional")
    assert u == -5.0 and v < -5.0 and du2 < 0.0  # saturated low, and u2' pushes lower
    assert ctrl.state.u2 == -3.0
    # Saturated the other way round (u2' < 0 pulls v back from +u_max): u2 integrates as usual.
    ctrl = Anneftcs(
        AnneftcsParams.from_table({**PAPER, "u_max": 5.0, "anti_windup": "conditional"}, 0.01, SYSTEM_21)
    )
    ctrl.state = AnneftcsState(ctrl.state.weights, u2=40.0, d_hat=0.0, prev_x1=0.49, prev_x2=0.5)
    assert ctrl.step(0.5, 0.5) == 5.0
    d = ctrl.diagnostics
    assert ctrl.state.u2 == pytest.approx(40.0 + 0.01 * (-12.0 * d.fhat - 15.0 * d.s / (abs(d.s) + 0.05)))


def test_back_calculation_adds_the_tracking_term():
    ctrl, u, v, du2 = _saturated_step(anti_windup="back_calculation", anti_windup_time=0.05)
    # Q = 1 for system (21): v_sat = u. u2(k+1) = u2 + Ts (u2' + (v_sat - v) / Tt).
    assert ctrl.state.u2 == pytest.approx(-3.0 + 0.01 * (du2 + (u - v) / 0.05), rel=1e-12)
    assert ctrl.state.u2 > -3.0  # pulled back toward the limit despite u2' < 0


# --- parameter checks -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("over", "key"),
    [
        ({"leakage": "mu"}, "leakage"),
        ({"leakage": "sigma"}, "leakage_gain"),  # a leak of 0 would silently be the paper's law
        ({"leakage": "e", "leakage_gain": -1.0}, "leakage_gain"),
        ({"leakage": "sigma", "leakage_gain": 500.0}, "leakage_gain"),  # Ts (1/gamma) sigma = 1
        ({"anti_windup": "clamp"}, "anti_windup"),
        ({"anti_windup": "conditional", "u_max": None}, "anti_windup"),
        ({"anti_windup": "back_calculation", "anti_windup_time": 0.005}, "anti_windup_time"),
        ({"anti_windup_time": 0.0}, "anti_windup_time"),
    ],
)
def test_bad_option_values_are_refused_naming_the_key(over, key):
    table = {**PAPER, **over}
    if table.get("u_max") is None:
        table.pop("u_max")
    with pytest.raises(ParamError) as err:
        AnneftcsParams.from_table(table, 0.01, SYSTEM_21)
    assert err.value.key == key
