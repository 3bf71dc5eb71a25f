"""Plant realism ([plant.realism], hil.sim.realism): true plant, actuator and sensor, hand-checked.

Each case asserts numbers worked out by hand (or by a hand-written RK4), and the plant
emulator is checked to be the simulation's plant, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from firmware_model import SYSTEM_17, SYSTEM_21
from hil.cli import main
from hil.links.can.bus import parse_bus_spec
from hil.nodes.runner import plant_node, run_hil
from hil.scenario.config import Criterion, Scenario, load_scenario
from hil.scenario.criteria import evaluate
from hil.sim.plant import PlantSimulator
from hil.sim.realism import Realism, RealisticPlant
from hil.sim.simulate import build_plant, simulate
from hil.trace import COLUMNS, REALISM_COLUMNS
from tests.conftest import CONFIGS

GOOD = (CONFIGS / "paper_sec5_2.toml").read_text()
TS = 0.01
X0 = (1.0, -1.0)


def with_realism(tmp_path: Path, table: str, duration: float | None = None, name: str = "r") -> Scenario:
    """paper_sec5_2 with a ``[plant.realism]`` table (TOML lines) and optionally a shorter run."""
    text = GOOD.replace("[fault]\n", f"[plant.realism]\n{table}\n\n[fault]\n", 1)
    if duration is not None:
        text = text.replace("duration = 30.0 ", f"duration = {duration} ", 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return load_scenario(path)


def plant(realism: Realism, model=SYSTEM_21, fault=lambda t: 0.0) -> RealisticPlant:
    return RealisticPlant(PlantSimulator(realism.true_model(model), fault, X0, TS), realism)


def open_loop(realism: Realism, n: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive the plant with a fixed command sequence; (measured, true, applied) per sample.

    u = -2 + 0.5 sin(0.05 k) keeps system (21) near its stable equilibrium x1 = -1.75.
    """
    p = plant(realism)
    measured, true, applied = [], [], []
    for k in range(n):
        measured.append(p.measured())
        true.append((p.x1, p.x2))
        p.advance(0.5 * math.sin(0.05 * k) - 2.0)
        applied.append(p.u_applied)
    return np.array(measured), np.array(true), np.array(applied)


# -- default: nothing changes ----------------------------------------------------------------


def test_default_is_the_ideal_plant_and_the_simulation_is_unchanged_bit_for_bit(sec52, tmp_path):
    assert sec52.realism == Realism() and not sec52.realism.active
    assert Realism().true_model(SYSTEM_21) is SYSTEM_21  # the very same G and Q calls
    plain = simulate(sec52, "anneftcs")
    assert tuple(plain.data) == COLUMNS  # no realism columns without the table
    # A table that asks for nothing (all keys at their ideal values) is the ideal plant.
    ideal = with_realism(tmp_path, "input_gain = 1.0\ng_scale = 1.0\nnoise_std = 0.0\ndelay = 0", 3.0)
    assert not ideal.realism.active
    short = simulate(replace(sec52, duration=3.0), "anneftcs")
    again = simulate(ideal, "anneftcs")
    for c in COLUMNS:
        assert again[c].tobytes() == short[c].tobytes(), c
    assert short["x1"].tobytes() == plain["x1"][:300].tobytes()


# -- transport delay ---------------------------------------------------------------------------


def test_one_sample_of_delay_shifts_the_measurement_by_exactly_one_sample():
    undelayed, true0, _ = open_loop(Realism())
    delayed, true1, _ = open_loop(Realism(delay=1))
    assert true1.tobytes() == true0.tobytes()  # open loop: the plant itself is not delayed
    assert tuple(delayed[0]) == X0  # the first sample repeats x0
    assert delayed[1:].tobytes() == undelayed[:-1].tobytes()  # then y_k = x_(k-1), to the bit
    three, _, _ = open_loop(Realism(delay=3))
    assert [tuple(r) for r in three[:3]] == [X0] * 3
    assert three[3:].tobytes() == undelayed[:-3].tobytes()


def test_noise_is_added_at_the_sensor_so_the_delayed_noisy_series_is_the_noisy_one_shifted():
    noisy, _, _ = open_loop(Realism(noise_std_x1=1e-3, noise_std_x2=1e-3, seed=4))
    both, _, _ = open_loop(Realism(noise_std_x1=1e-3, noise_std_x2=1e-3, seed=4, delay=2))
    assert both[2:].tobytes() == noisy[:-2].tobytes()


def test_closed_loop_with_delay_the_controller_sees_the_true_state_of_the_previous_sample(tmp_path):
    sc = with_realism(tmp_path, "delay = 1", 3.0)
    tr = simulate(sc, "anneftcs")
    assert tuple(tr.data) == COLUMNS + REALISM_COLUMNS
    assert (tr["x1"][0], tr["x2"][0]) == X0
    assert tr["x1"][1:].tobytes() == tr["x1_true"][:-1].tobytes()
    assert tr["x2"][1:].tobytes() == tr["x2_true"][:-1].tobytes()
    assert tr["u_applied"].tobytes() == tr["u"].tobytes()  # no actuator limits here


# -- measurement noise -------------------------------------------------------------------------


def test_noise_of_std_1e_3_over_3000_samples_has_the_right_mean_and_std_and_follows_its_seed():
    n, std = 3000, 1e-3
    measured, true, _ = open_loop(Realism(noise_std_x1=std, noise_std_x2=std, seed=11), n)
    noise = measured - true
    for channel in (0, 1):
        e = noise[:, channel]
        assert abs(e.mean()) < 3 * std / math.sqrt(n)  # 5.5e-5
        assert abs(e.std() - std) < 0.05 * std
    same, true_same, _ = open_loop(Realism(noise_std_x1=std, noise_std_x2=std, seed=11), n)
    assert same.tobytes() == measured.tobytes() and true_same.tobytes() == true.tobytes()
    other, _, _ = open_loop(Realism(noise_std_x1=std, noise_std_x2=std, seed=12), n)
    assert np.count_nonzero(other != measured) == 2 * n
    # The noise is numpy's default_rng(seed), two standard normals per sample (x1, x2).
    z = np.random.default_rng(11).standard_normal(2 * n).reshape(n, 2)
    assert np.array_equal(noise, (true + std * z) - true)


def test_noise_on_one_channel_leaves_the_other_exact_and_the_same_draws_on_the_noisy_one():
    measured, true, _ = open_loop(Realism(noise_std_x1=2e-3, seed=5), 500)
    assert measured[:, 1].tobytes() == true[:, 1].tobytes()
    both, _, _ = open_loop(Realism(noise_std_x1=2e-3, noise_std_x2=1.0, seed=5), 500)
    assert both[:, 0].tobytes() == measured[:, 0].tobytes()


def test_a_copied_state_replays_the_same_noise():
    r = Realism(noise_std_x1=1.0, noise_std_x2=1.0, seed=3)
    s = r.initial_state(X0, TS)
    for _ in range(5):
        s, _ = r.step(s, 0.0, 0.0, 0.0)
    branch = s.copy()
    run = []
    for state in (s, branch):
        ys = []
        for _ in range(10):
            ys.append(r.output(state, 0.0, 0.0))
            state, _ = r.step(state, 0.0, 0.0, 0.0)
        run.append(ys)
    assert run[0] == run[1] and len(set(run[0])) == 10


# -- actuator ----------------------------------------------------------------------------------


def test_saturation_gives_the_plant_exactly_u_limit():
    r = Realism(u_limit=100.0)
    s = r.initial_state(X0, TS)
    assert r.actuate(s, 200.0) == 100.0 and r.actuate(s, -200.0) == -100.0 and r.actuate(s, 42.5) == 42.5
    p = plant(r)
    p.advance(200.0)
    assert p.u_applied == 100.0
    ref = PlantSimulator(SYSTEM_21, lambda t: 0.0, X0, TS)
    ref.advance(100.0)
    assert (p.x1, p.x2) == (ref.x1, ref.x2)


@pytest.mark.parametrize("d", [1200.0, 1000.0, 700.0])
def test_rate_limit_reaches_a_step_after_ceil_of_its_size_over_d_ts_samples_d_ts_at_a_time(d):
    r = Realism(du_limit=d)  # per second
    per_sample = d * TS
    steps = math.ceil(50.0 / per_sample)  # 1200: 12 a sample, 5 samples; 1000: 5; 700: 8
    assert steps == {1200.0: 5, 1000.0: 5, 700.0: 8}[d]
    s = r.initial_state(X0, TS)  # the actuator starts at rest, u = 0
    applied = []
    for _ in range(steps + 3):
        s, u = r.step(s, 0.0, 0.0, 50.0)
        applied.append(u)
    assert applied[steps - 1] == 50.0 and applied[steps - 2] < 50.0
    assert applied[steps:] == [50.0] * 3
    expected = [0.0]
    for _ in range(steps - 1):
        expected.append(expected[-1] + per_sample)  # each step exactly D Ts
    assert applied[: steps - 1] == expected[1:]
    if d == 1200.0:
        assert applied == [12.0, 24.0, 36.0, 48.0, 50.0, 50.0, 50.0, 50.0]
    # And back down, as fast.
    s, u = r.step(s, 0.0, 0.0, -50.0)
    assert u == 50.0 - per_sample


def test_rate_limit_then_saturation_on_the_actuator_position():
    r = Realism(du_limit=3000.0, u_limit=100.0)  # 30 a sample
    s = r.initial_state(X0, TS)
    out = []
    for cmd in (200.0, 200.0, 200.0, 200.0, 200.0, -200.0):
        s, u = r.step(s, 0.0, 0.0, cmd)
        out.append(u)
    # 30, 60, 90, then 120 saturated to 100; the slew starts from the position 100, no wind-up.
    assert out == [30.0, 60.0, 90.0, 100.0, 100.0, 70.0]


# -- true plant differs from the nominal model ----------------------------------------------------


def hand_rk4(x1: float, x2: float, u: float, q: float, g: float, h: float, n: int) -> tuple[float, float]:
    """System (21) with G scaled by g and Q = q, no fault, n RK4 steps of h: written out by hand."""

    def G(a: float, b: float) -> float:
        return g * (-a - 3.0 * b + math.exp(0.8 * a))

    for _ in range(n):
        a1, b1 = x2, G(x1, x2) + q * u
        a2, b2 = x2 + h / 2 * b1, G(x1 + h / 2 * a1, x2 + h / 2 * b1) + q * u
        a3, b3 = x2 + h / 2 * b2, G(x1 + h / 2 * a2, x2 + h / 2 * b2) + q * u
        a4, b4 = x2 + h * b3, G(x1 + h * a3, x2 + h * b3) + q * u
        x1 += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        x2 += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return x1, x2


@pytest.mark.parametrize("q,g", [(0.8, 1.0), (1.0, 1.25), (0.8, 0.9)])
def test_input_gain_and_g_scale_match_a_hand_written_rk4_of_the_perturbed_plant(q, g):
    u = 7.0
    p = plant(Realism(input_gain=q, g_scale=g))
    p.advance(u)
    want = hand_rk4(X0[0], X0[1], u, q, g, TS / 10, 10)
    assert (p.x1, p.x2) == want  # the same operations in the same order: the same bits
    nominal = hand_rk4(X0[0], X0[1], u, 1.0, 1.0, TS / 10, 10)
    assert (p.x1, p.x2) != nominal
    if g == 1.0:
        # 20 % less input gain: x2 gains 0.2 u Ts = 0.014 less over the period, less the
        # damping -3 x2 takes back meanwhile (about 3 Ts / 2 = 1.5 % of it).
        assert p.x2 - nominal[1] == pytest.approx(-(1.0 - q) * u * TS * (1 - 1.5 * TS), rel=1e-3)


def test_another_true_model_is_resolved_as_the_plant_model_is(tmp_path):
    sc = with_realism(tmp_path, 'model = "system17"\ninput_gain = 0.8', 1.0)
    assert sc.model is SYSTEM_21 and sc.realism.model is SYSTEM_17  # the controller keeps its model
    p = build_plant(sc)
    assert p.sim.model.name == "system17 (Q x0.8)"
    assert p.sim.model.G(0.5, 0.25) == SYSTEM_17.G(0.5, 0.25) and p.sim.model.Q(0.5, 0.25) == 0.8
    custom = with_realism(tmp_path, 'model = "tests.custom_plant:make_model"', 1.0, name="custom")
    assert custom.realism.model.name == "custom_linear"
    assert build_plant(custom).sim.model is custom.realism.model


# -- what the trace shows and the criteria judge ---------------------------------------------------


def test_criteria_judge_the_true_state_not_the_noisy_measurement(tmp_path):
    sc = with_realism(tmp_path, "noise_std = 0.05\nseed = 2", 3.0)
    tr = simulate(sc, "anneftcs")
    m = (tr["t"] >= 2.0 - 1e-9) & (tr["t"] < 3.0 - 1e-9)
    true_max = float(np.max(np.abs(tr["x1_true"][m])))
    measured_max = float(np.max(np.abs(tr["x1"][m])))
    assert measured_max > true_max + 0.05  # the noise is large enough to tell them apart
    (result,) = evaluate(tr, [Criterion("max_abs_y", 2.0, 3.0, max=1.0)])
    assert result.value == true_max
    noise = tr["x1"] - tr["x1_true"]
    assert abs(noise.std() - 0.05) < 0.05 * 0.05


def test_csv_has_the_realism_columns_after_the_usual_ones(tmp_path):
    sc = with_realism(tmp_path, "u_limit = 20.0", 0.5)
    tr = simulate(sc, "anneftcs")
    assert float(np.max(np.abs(tr["u_applied"]))) == 20.0 and float(np.max(np.abs(tr["u"]))) > 20.0
    out = tmp_path / "r.csv"
    tr.write_csv(out)
    head, first = out.read_text().splitlines()[:2]
    assert head.split(",") == [*COLUMNS, *REALISM_COLUMNS]
    assert [float(v) for v in first.split(",")][-3:] == [tr["x1_true"][0], tr["x2_true"][0], tr["u_applied"][0]]


# -- the plant emulator is the simulation's plant ------------------------------------------------------

REALISTIC = """input_gain = 0.8
g_scale = 1.1
noise_std = 1e-3
seed = 7
delay = 1
u_limit = 25.0
du_limit = 2000.0"""


def test_the_emulator_builds_the_same_realistic_plant(tmp_path):
    from hil.links.open import open_link

    sc = with_realism(tmp_path, REALISTIC, 3.0)
    link = open_link(parse_bus_spec("virtual:realism-node"), "plant", sc)
    try:
        node = plant_node(sc, link, lockstep=True, steps=300)
    finally:
        link.shutdown()
    assert isinstance(node.plant, RealisticPlant) and node.plant.realism == sc.realism
    assert node.plant.sim.model.name == "system21 (G x1.1, Q x0.8)"


def test_lockstep_emulator_gives_the_same_u_and_x1_as_hil_sim_bit_for_bit(tmp_path):
    sc = replace(with_realism(tmp_path, REALISTIC, 3.0), criteria=())
    sim = simulate(sc, "anneftcs", codec=True)
    assert float(np.max(np.abs(sim["u"]))) > 25.0  # the saturation is at work
    assert np.any(sim["u_applied"] != sim["u"])
    outcome, plant_code = run_hil(
        sc, parse_bus_spec("virtual:realism"), lockstep=True, duration=None, keep_trace=True
    )
    assert plant_code == 0
    tr = outcome.trace
    assert len(tr) == 300 and outcome.stats.cycles == 300
    assert tr["u"].tobytes() == sim["u"].tobytes()
    assert tr["x1"].tobytes() == sim["x1"].tobytes()  # the measurement the controller got
    assert tr["x2"].tobytes() == sim["x2"].tobytes()
    assert np.array_equal(tr["t"], sim["t"])
    assert not np.array_equal(sim["x1"], sim["x1_true"])  # and it is not the true state


# -- bad values ---------------------------------------------------------------------------------------

BAD = [
    ("noise_negative", "noise_std = -1e-3", "'noise_std'"),
    ("noise_x2_text", 'noise_std_x2 = "high"', "'noise_std_x2'"),
    ("delay_float", "delay = 1.5", "'delay'"),
    ("delay_negative", "delay = -1", "'delay'"),
    ("u_limit_zero", "u_limit = 0.0", "'u_limit'"),
    ("du_limit_negative", "du_limit = -5.0", "'du_limit'"),
    ("input_gain_zero", "input_gain = 0.0", "'input_gain'"),
    ("seed_negative", "seed = -3", "'seed'"),
    ("unknown_key", "nosie_std = 1e-3", "'nosie_std'"),
    ("bad_model", 'model = "system99"', "[plant.realism] model: unknown model 'system99'"),
    ("bad_model_import", 'model = "no_such_pkg.mod:M"', "[plant.realism] model: cannot import"),
]


@pytest.mark.parametrize("name,table,needle", BAD, ids=[b[0] for b in BAD])
def test_a_bad_realism_value_is_one_line_naming_the_file_and_key(tmp_path, capsys, name, table, needle):
    text = GOOD.replace("[fault]\n", f"[plant.realism]\n{table}\n\n[fault]\n", 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    code = main(["sim", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"hil: error: {path}: [plant.realism]")
    assert needle in lines[0]


def test_realism_that_is_not_a_table_is_one_line(tmp_path, capsys):
    path = tmp_path / "not_table.toml"
    path.write_text(GOOD.replace('model = "system21"', 'model = "system21"\nrealism = 3', 1))
    assert main(["sim", str(path)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"hil: error: {path}: [plant]") and "'realism'" in line
