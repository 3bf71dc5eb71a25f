"""The native RK4 of the built-in plants (hil/sim/_native.c) gives the Python path's bits.

hil/sim/plant.py's ``_rk4`` is the definition; the native path is only its speed. Without a
C compiler the package is built without it, and these tests skip (a failure in CI, where
``.ci/run`` builds it: the skip's reason is not one tests/conftest.py allows there); with a
compiler on the machine and no extension, they fail: the build broke.
"""

from __future__ import annotations

import math
import os
import random
import shutil

import pytest

from firmware_model import SYSTEM_17, SYSTEM_21, NominalModel
from hil.scenario.config import load_scenario
from hil.scenario.faults import FaultProfile, Piece, paper_eq18, paper_eq22
from hil.sim import plant as plant_mod
from hil.sim.plant import PlantDiverged, PlantSimulator, scaled_model
from hil.sim.simulate import simulate
from tests.conftest import ROOT

if not plant_mod.native_available():
    if os.environ.get("HIL_NO_NATIVE", "") not in ("", "0"):
        pytest.skip("HIL_NO_NATIVE is set: the native plant is turned off", allow_module_level=True)
    if shutil.which("cc") or shutil.which("gcc"):  # a compiler, yet no extension: the build broke
        pytest.fail("a C compiler is here but hil.sim._native is not built: reinstall", pytrace=False)
    pytest.skip("the native plant is not built (no C compiler at install)", allow_module_level=True)

PROFILES = {
    "none": FaultProfile("none", ()),
    "eq18": paper_eq18(),
    "eq22": paper_eq22(),
    "every kind": FaultProfile(
        "mixed",
        (
            Piece("step", 1.0, math.inf, value=-0.3),
            Piece("ramp", 2.0, 9.0, slope=0.4, offset=0.1),
            Piece("sine", 3.0, 12.0, amplitude=0.7, period=2.5, phase=0.3, offset=-0.2),
            Piece("chirp", 5.0, 15.0, amplitude=1.1, f0=0.1, f1=2.0, phase=0.5, offset=0.05),
            Piece("constant", 7.0, 7.013, value=5.0),  # shorter than a period: edges inside one
        ),
    ),
}


def bits(x: float) -> str:
    return x.hex()


@pytest.mark.parametrize("model", [SYSTEM_17, SYSTEM_21], ids=lambda m: m.name)
@pytest.mark.parametrize("profile", PROFILES, ids=str)
@pytest.mark.parametrize("ts,substeps", [(0.01, 10), (0.001, 3), (0.05, 1)])
def test_native_and_python_paths_give_the_same_bits_for_every_state_over_1500_periods(model, profile, ts, substeps):
    rng = random.Random(f"{model.name}{profile}{ts}")
    fault = PROFILES[profile]
    fast = PlantSimulator(model, fault, (0.3, -0.2), ts, substeps)
    slow = PlantSimulator(model, fault, (0.3, -0.2), ts, substeps, native=False)
    assert fast._native is not None and slow._native is None
    for _ in range(1500):
        # a stabilising command plus noise, so the state stays in range for the whole run
        u = -4.0 * fast.x1 - 3.0 * fast.x2 - math.exp(0.8 * fast.x1) + rng.gauss(0.0, 0.5)
        fast.advance(u)
        slow.advance(u)
        assert (bits(fast.x1), bits(fast.x2)) == (bits(slow.x1), bits(slow.x2))
    assert fast.k == slow.k == 1500


@pytest.mark.parametrize("g,q", [(1.1, 1.0), (1.0, 0.8), (0.9, 1.25)])
@pytest.mark.parametrize("model", [SYSTEM_17, SYSTEM_21], ids=lambda m: m.name)
def test_a_realism_scaled_builtin_model_takes_the_native_path_and_gives_the_python_paths_bits(model, g, q):
    scaled = scaled_model(model, g, q)
    fast = PlantSimulator(scaled, paper_eq22(), (0.2, 0.1), 0.01)
    slow = PlantSimulator(scaled, paper_eq22(), (0.2, 0.1), 0.01, native=False)
    assert fast._native is not None and fast._native[2:] == (g, q)
    rng = random.Random(f"{model.name}{g}{q}")
    for _ in range(3000):
        u = -4.0 * fast.x1 - 3.0 * fast.x2 - math.exp(0.8 * fast.x1) + rng.gauss(0.0, 0.5)
        fast.advance(u)
        slow.advance(u)
        assert (bits(fast.x1), bits(fast.x2)) == (bits(slow.x1), bits(slow.x2))


def test_hil_sim_of_sec_5_2_gives_the_same_trace_to_the_bit_with_and_without_the_native_path(monkeypatch):
    sc = load_scenario(ROOT / "configs" / "paper_sec5_2.toml")
    fast = simulate(sc, "anneftcs")
    monkeypatch.setenv("HIL_NO_NATIVE", "1")
    assert not plant_mod.native_available()
    slow = simulate(sc, "anneftcs")
    assert fast.data.keys() == slow.data.keys()
    for column in fast.data:
        assert fast.data[column].tobytes() == slow.data[column].tobytes(), column
    assert len(fast.data["t"]) == 3000


def test_hil_sim_with_a_scaled_true_plant_and_sensor_noise_gives_the_same_trace_on_both_paths(tmp_path, monkeypatch):
    from hil.sim.simulate import build_plant

    text = (ROOT / "configs" / "paper_sec5_2.toml").read_text()
    table = "[plant.realism]\ng_scale = 1.1\ninput_gain = 0.9\nnoise_std = 0.001\n\n"
    path = tmp_path / "scaled.toml"
    path.write_text(text.replace("[fault]\n", table + "[fault]\n", 1))
    sc = load_scenario(path)
    assert build_plant(sc).sim._native is not None
    fast = simulate(sc, "anneftcs")
    monkeypatch.setenv("HIL_NO_NATIVE", "1")
    assert build_plant(sc).sim._native is None
    slow = simulate(sc, "anneftcs")
    assert "x1_true" in fast.data and fast.data.keys() == slow.data.keys()
    for column in fast.data:
        assert fast.data[column].tobytes() == slow.data[column].tobytes(), column


def test_a_diverging_plant_is_the_same_one_line_error_on_both_paths():
    messages = []
    for native in (True, False):
        sim = PlantSimulator(SYSTEM_21, paper_eq22(), (0.0, 0.0), 0.01, native=native)
        with pytest.raises(PlantDiverged) as err:
            for _ in range(2000):
                sim.advance(1e6)
        messages.append((str(err.value), sim.k))
        assert math.isnan(sim.x1) and math.isnan(sim.x2)
    assert messages[0] == messages[1]
    assert "plant state diverged at t = " in messages[0][0] and "OverflowError" in messages[0][0]


def test_models_and_faults_the_native_path_does_not_know_take_the_python_path(monkeypatch):
    custom = NominalModel("custom", lambda x1, x2: -x1 - x2, lambda x1, x2: 2.0)
    scaled = NominalModel("system21 (G x1.1)", lambda x1, x2: 1.1 * SYSTEM_21.G(x1, x2), SYSTEM_21.Q)
    assert PlantSimulator(custom, paper_eq22(), (0.0, 0.0), 0.01)._native is None
    assert PlantSimulator(scaled, paper_eq22(), (0.0, 0.0), 0.01)._native is None
    assert PlantSimulator(SYSTEM_21, lambda t: 0.5, (0.0, 0.0), 0.01)._native is None
    assert PlantSimulator(SYSTEM_21, paper_eq22(), (0.0, 0.0), 0.01)._native is not None
    monkeypatch.setenv("HIL_NO_NATIVE", "1")
    assert PlantSimulator(SYSTEM_21, paper_eq22(), (0.0, 0.0), 0.01)._native is None
