"""The controller firmware in C (firmware/) back to back with firmware_model, to the bit.

firmware/core is a port of firmware_model with the same floating-point operations in the same
order; on this host (glibc's exp and sqrt in both) every command, every diagnostic and every
state after every step must be the same bits. Driven here through ctypes (firmware.binding):
100,000 random steps of the Sec. 5.2 ANNEFTCS and of the Sec. 5.1 ISMC (30,000 of each ANNEFTCS
option variant, 100,000 of each ISMC one), with gaps, restarts, resets, frozen adaptation and
unusable states among them, and the built-in scenarios' closed loops through
``hil.sim.simulate`` with the C controller in firmware_model's place. The parameters the C side
uses come from the generated header, which must not be stale.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import random
import shutil
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware import binding, build, gen_params
from firmware.binding import CAnneftcs, CIsmc, Core
from firmware_model import (
    SYSTEM_21,
    Anneftcs,
    AnneftcsParams,
    Ismc,
    IsmcParams,
    ModelError,
    NominalModel,
)
from hil.scenario.config import Scenario, load_scenario
from hil.sim.simulate import simulate
from hil.trace import COLUMNS
from tests.conftest import ROOT, in_ci

STEPS = 100_000
# Each ANNEFTCS option variant: fewer, so that the file stays within ~20 s on a busy machine (a
# step of firmware_model in the loop is ~18 us with its plant and recording); 7 variants still
# add 210,000 steps, with every option acting on hundreds of them or more.
VARIANT_STEPS = 30_000


# ---- the generated header ------------------------------------------------------------------


def test_the_generated_header_is_not_stale() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "firmware.gen_params", "--check"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr.strip() or proc.stdout.strip()


def test_the_check_names_a_stale_header_in_one_line_and_exits_1(tmp_path: Path) -> None:
    stale = tmp_path / "params.h"
    stale.write_text(gen_params.HEADER.read_text().replace("0x1.8000000000000p+3", "0x1.8000000000001p+3", 1))
    proc = subprocess.run(
        [sys.executable, "firmware/gen_params.py", "--check", "--output", str(stale)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and f"{stale} is stale" in proc.stderr


def test_the_generator_is_deterministic_and_writes_the_committed_bytes() -> None:
    first, second = gen_params.render(gen_params.builtin_entries()), gen_params.render(gen_params.builtin_entries())
    assert first == second == gen_params.HEADER.read_text(encoding="utf-8")
    assert first.count("static const fw_anneftcs_params ") == 3 and first.count("static const fw_ismc_params ") == 3


def test_the_generator_refuses_a_user_model_naming_scenario_and_model(sec52: Scenario) -> None:
    user = dataclasses.replace(sec52, model=NominalModel("system21", SYSTEM_21.G, SYSTEM_21.Q))  # a copy: not ours
    with pytest.raises(gen_params.GenError) as err:
        gen_params.render([gen_params.entry("mine", user)])
    assert str(err.value) == (
        "mine: [controller.anneftcs]: the nominal model 'system21' is a user model (Python callables G, Q); "
        "the firmware carries only the built-in models system17, system21"
    )


# ---- the library -----------------------------------------------------------------------------


def _gcc() -> str:
    gcc = build.find_compiler()
    if gcc is None:
        if in_ci():
            pytest.fail("gcc is missing: the firmware core (firmware/core) cannot be built")
        pytest.skip("gcc is not installed: the firmware core is C")
    return gcc


@pytest.fixture(scope="module")
def core(tmp_path_factory: pytest.TempPathFactory) -> Core:
    """firmware/core built with the system gcc and the Makefile's flags into a tmp dir."""
    gcc = _gcc()
    return Core(build.build_shared(tmp_path_factory.mktemp("fwcore"), cc=gcc))


def test_the_library_builds_with_the_required_flags_and_no_warning(core: Core) -> None:
    flags = build.cflags()
    for flag in ("-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"):
        assert flag in flags
    assert core.max_centres == 64
    assert core.scenario_names() == ["paper_sec5_1_ismc", "paper_sec5_2", "tuned_sec5_2"]


def test_the_headers_tables_are_firmware_models_params_byte_for_byte(core: Core) -> None:
    for entry in gen_params.builtin_entries():
        c = core.scenario(entry.name)
        assert c.controller == gen_params.CONTROLLERS[entry.controller].value
        assert entry.anneftcs is not None and entry.ismc is not None
        # The C compiler's struct from the header's names and literals against one filled here
        # from firmware_model's objects: enum values, field order and every bit of every double.
        assert bytes(c.anneftcs.contents) == bytes(core.anneftcs_params(entry.anneftcs)), entry.name
        assert bytes(c.ismc.contents) == bytes(core.ismc_params(entry.ismc)), entry.name
    assert not core.lib.fw_scenario_find(b"no_such_scenario")


def _compile_header(tmp: Path, header: str, defines: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    """Compile a translation unit that includes ``header`` as generated/params.h."""
    (tmp / "core").mkdir(exist_ok=True)
    (tmp / "generated").mkdir(exist_ok=True)
    shutil.copy(build.HERE / "core" / "fw_core.h", tmp / "core" / "fw_core.h")
    (tmp / "generated" / "params.h").write_text(header)
    (tmp / "use.c").write_text(
        '#include "generated/params.h"\nint fw_use(void);\nint fw_use(void) { return FW_SCENARIOS[0].anneftcs->rbf.n_centres; }\n'
    )
    cmd = [_gcc(), *build.cflags(), *defines, "-c", "use.c", "-o", "use.o"]
    return subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("centres", "compiles"), [(64, True), (65, False)])
def test_a_table_beyond_FW_MAX_CENTRES_fails_to_compile_by_its_static_check(
    tmp_path: Path, sec52: Scenario, centres: int, compiles: bool
) -> None:
    tables = {**sec52.controller_tables, "anneftcs": {**sec52.controller_tables["anneftcs"], "centres": centres}}
    big = dataclasses.replace(sec52, controller_tables=tables)
    proc = _compile_header(tmp_path, gen_params.render([gen_params.entry("big", big)]))
    assert (proc.returncode == 0) is compiles, proc.stderr
    if not compiles:
        assert "fw_static_assert_big_anneftcs_needs_FW_MAX_CENTRES_of_65" in proc.stderr


def test_the_committed_header_fails_to_compile_for_a_target_with_fewer_centres(tmp_path: Path) -> None:
    proc = _compile_header(tmp_path, gen_params.HEADER.read_text(), ("-DFW_MAX_CENTRES=8",))
    assert proc.returncode != 0
    assert "fw_static_assert_paper_sec5_2_anneftcs_needs_FW_MAX_CENTRES_of_10" in proc.stderr


# ---- 100,000 random steps, back to back ----------------------------------------------------------
#
# The inputs come from a perturbed closed loop: firmware_model's controller drives a plant of
# the class (1) with its own nominal model and a random fault, and what it measures is spoiled
# at random: noise, spikes, samples lost (periods 2 and 3), steps without adaptation, restarts of
# the history, and now and then a state its model cannot take (nan, inf, or x1 = 1000, where exp
# overflows). A plant that runs away, and every few thousand steps anyway, starts a new episode
# from a random state with the controller reset. So the controller works where it would work,
# not on noise that makes its weights overflow (an open-loop random drive does that within a few
# thousand steps: s contains fhat, and W grows with s). The C controller is then replayed on the
# recorded inputs and must give the same bits at every step.

STATUS_OF = {"G": binding.FW_ERR_G_NOT_FINITE, "Q": binding.FW_ERR_Q_NOT_FINITE}
BAD_STATES = (math.nan, math.inf, -math.inf, 1000.0)


class _Record:
    """firmware_model's outputs and states per step, in the columns the C run's arrays give."""

    def __init__(self, ctrl: Anneftcs | Ismc):
        self.ctrl = ctrl
        self.status: list[int] = []
        self.outs: list[tuple[float, ...]] = []
        self.states: list[tuple[float, ...]] = []

    def step(self, x1: float, x2: float, adapt: bool, periods: int) -> float | None:
        """One step of the controller, recorded; None on a ModelError."""
        ctrl = self.ctrl
        try:
            u = ctrl.step(x1, x2, adapt, periods)
        except ModelError as exc:
            self.status.append(STATUS_OF[exc.function])
            self.outs.append((0.0,) * 8)  # u and the 7 diagnostics: zero, as the C run's record
            u = None
        else:
            self.status.append(0)
            self.outs.append((u, *ctrl.diagnostics))
        st = ctrl.state
        if isinstance(ctrl, Anneftcs):
            # has_prev, prev_x1, prev_x2 as the C state keeps them (0.0 without a previous sample)
            prev = (0, 0.0, 0.0) if st.prev_x1 is None else (1, st.prev_x1, st.prev_x2)
            self.states.append((*st.weights, st.u2, st.d_hat, *prev))
        else:
            self.states.append(st)
        return u

    def arrays(self) -> dict[str, np.ndarray]:
        o, s = np.array(self.outs, dtype=float), np.array(self.states, dtype=float)
        res = {"status": np.array(self.status), "u": o[:, 0]}
        res.update({f: o[:, 1 + i] for i, f in enumerate(("s", "fhat", "fault_estimate", "u1", "u2", "u_diag"))})
        res["saturated"] = o[:, 7]
        if isinstance(self.ctrl, Anneftcs):
            p = self.ctrl.params.rbf.size
            res["weights"] = s[:, :p]
            res.update({f: s[:, p + i] for i, f in enumerate(("u2_next", "d_hat", "has_prev", "prev_x1", "prev_x2"))})
        else:
            res["integral_x1"] = s[:, 0]
        return res


def _drive(ctrl: Anneftcs | Ismc, seed: int, n: int) -> tuple[dict[str, list[Any]], dict[str, np.ndarray]]:
    """n steps of the perturbed closed loop: the inputs the controller got, and what it did."""
    # The per-step draws at once (numpy), as plain Python values for the loop; only the rare
    # episode starts draw inside it.
    gen = np.random.default_rng(seed)
    periods_of = gen.choice([1, 2, 3], n, p=[0.8, 0.1, 0.1]).tolist()
    noise1, noise2 = gen.normal(0.0, 1e-3, n).tolist(), gen.normal(0.0, 1e-3, n).tolist()
    kind = gen.random(n).tolist()  # < 0.005: a spike; < 0.006: a state the model cannot take
    spike = gen.uniform(-0.5, 0.5, n).tolist()
    bad = gen.integers(0, 5, n).tolist()  # 0-3: x1 = BAD_STATES[i]; 4: x2 = inf
    adapts = (gen.random(n) < 0.9).tolist()
    restarts = (gen.random(n) < 0.01).tolist()
    rng = random.Random(seed)
    model, ts = ctrl.params.model, ctrl.params.ts
    G, Q = model.G, model.Q
    h = ts / 2.0  # the plant: 2 Euler substeps a period, u held (plausible states is all it must give)
    rec = _Record(ctrl)
    resets = [False] * n
    x1s, x2s = [0.0] * n, [0.0] * n
    x1 = x2 = u = t = 0.0
    left = 0  # steps left in this episode
    f0 = a = w = 0.0
    for k in range(n):
        periods = periods_of[k]
        new = left <= 0
        if not new:
            try:
                for _ in range(2 * periods):
                    f = f0 + a * math.sin(w * t)
                    x1, x2 = x1 + h * (x2 + f), x2 + h * (G(x1, x2) + Q(x1, x2) * u)
                    t += h
            except OverflowError:
                new = True
            new = new or not (abs(x1) < 3.0 and abs(x2) < 20.0)  # ran away (or nan)
        if new:  # a new episode: a random start and fault, the controller reset
            x1, x2, u, t, periods_of[k] = rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 0.0, 0.0, 1
            f0, a, w = rng.uniform(-2.0, 2.0), rng.uniform(0.0, 1.0), 2.0 * math.pi * rng.uniform(0.05, 0.5)
            left = rng.randint(1000, 8000)
            ctrl.reset()
            resets[k] = True
        left -= 1
        m1, m2 = x1 + noise1[k], x2 + noise2[k]
        if kind[k] < 0.005:  # a spike: a large s for one step
            m1 += spike[k]
        elif kind[k] < 0.006:  # a state the model cannot take
            if bad[k] < 4:
                m1 = BAD_STATES[bad[k]]
            else:
                m2 = math.inf
        if restarts[k]:
            ctrl.restart_history()
        step_u = rec.step(m1, m2, adapts[k], periods_of[k])
        if step_u is not None:
            u = step_u  # else the plant holds the last command
        x1s[k], x2s[k] = m1, m2
    inp = {"x1": x1s, "x2": x2s, "adapt": adapts, "periods": periods_of, "restart": restarts, "reset": resets}
    return inp, rec.arrays()


def _python_run(ctrl: Anneftcs | Ismc, inp: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """firmware_model replayed on recorded inputs."""
    rec = _Record(ctrl)
    for x1, x2, a, n, r, z in zip(*(inp[k] for k in ("x1", "x2", "adapt", "periods", "restart", "reset"))):
        if z:
            ctrl.reset()
        if r:
            ctrl.restart_history()
        rec.step(x1, x2, a, n)
    return rec.arrays()


def _c_run(ctrl: CAnneftcs | CIsmc, inp: Mapping[str, Any]) -> dict[str, np.ndarray]:
    out, st = ctrl.run(inp["x1"], inp["x2"], inp["adapt"], inp["periods"], inp["restart"], inp.get("reset"))
    d = out["diag"]
    res = {"status": out["status"].astype(int), "u": out["u"]}
    res.update({f: d[f] for f in ("s", "fhat", "fault_estimate", "u1", "u2")})
    res["u_diag"], res["saturated"] = d["u"], d["saturated"].astype(float)
    if isinstance(ctrl, CAnneftcs):
        res["weights"] = st["weights"][:, : ctrl.n_centres]
        res["u2_next"], res["d_hat"], res["has_prev"] = st["u2"], st["d_hat"], st["has_prev"].astype(float)
        res["prev_x1"], res["prev_x2"] = st["prev_x1"], st["prev_x2"]
    else:
        res["integral_x1"] = st["integral_x1"]
    return res


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _assert_bit_identical(py: Mapping[str, np.ndarray], c: Mapping[str, np.ndarray]) -> None:
    """Every column equal to the bit; a difference names the column, step and both values."""
    assert py.keys() == c.keys()
    assert np.array_equal(py["status"], c["status"]), f"status differs at step {np.flatnonzero(py['status'] != c['status'])[:5]}"
    for key in py:
        if key == "status":
            continue
        a, b = _bits(py[key]), _bits(c[key])
        assert a.shape == b.shape, key
        if not np.array_equal(a, b):
            i = int(np.flatnonzero((a != b).reshape(len(a), -1).any(axis=1))[0])
            pytest.fail(f"{key} differs at step {i}: python {py[key][i]!r}, C {c[key][i]!r}")


def _anneftcs_params(scenario: Scenario, **overrides: Any) -> AnneftcsParams:
    table = {**scenario.controller_tables["anneftcs"], **overrides}
    return AnneftcsParams.from_table(table, scenario.ts, scenario.model)


def _ismc_params(scenario: Scenario, **overrides: Any) -> IsmcParams:
    table = {**scenario.controller_tables["ismc"], **overrides}
    return IsmcParams.from_table(table, scenario.ts, scenario.model)


def _back_to_back(
    py: Anneftcs | Ismc, c: CAnneftcs | CIsmc, seed: int, n: int
) -> tuple[dict[str, list[Any]], dict[str, np.ndarray]]:
    """firmware_model in the perturbed loop, the C controller replayed on its inputs: every
    column bit-identical. Returns the inputs and the C run's columns."""
    inp, py_res = _drive(py, seed, n)
    c_res = _c_run(c, inp)
    _assert_bit_identical(py_res, c_res)
    assert len(c_res["u"]) == n
    # every state the model cannot take refused, nothing else
    unusable = sum(not (abs(x1) < 1000.0 and abs(x2) < 1000.0) for x1, x2 in zip(inp["x1"], inp["x2"]))
    assert int((c_res["status"] != 0).sum()) == unusable
    return inp, c_res


def test_anneftcs_sec5_2_is_bit_identical_over_100000_random_steps(core: Core, sec52: Scenario) -> None:
    inp, c = _back_to_back(sec52.build_controller("anneftcs"), CAnneftcs.from_scenario(core, "paper_sec5_2"), 52, STEPS)
    assert int((c["status"] != 0).sum()) >= 50  # model errors among them
    assert sum(inp["reset"]) >= 15  # episodes, each from the initial state
    assert sum(inp["restart"]) >= 800  # steps with s from its identity (no previous sample)
    assert sum(n > 1 for n in inp["periods"]) >= 15_000  # gaps of 2 and 3 periods
    assert sum(not a for a in inp["adapt"]) >= 8_000  # steps without adaptation
    assert float(np.abs(c["weights"]).max()) < 50.0  # where a controller works: no runaway weights


def test_ismc_sec5_1_is_bit_identical_over_100000_random_steps(core: Core, sec51: Scenario) -> None:
    inp, c = _back_to_back(sec51.build_controller("ismc"), CIsmc.from_scenario(core, "paper_sec5_1_ismc"), 51, STEPS)
    assert int((c["status"] != 0).sum()) >= 50 and sum(inp["reset"]) >= 15


# Each variant turns on options the built-in scenarios leave off, and counts the steps on which
# the option acted, at least the given number (a variant whose option never acted would prove
# nothing). ``r`` holds the C run's columns, ``a`` whether each step adapted.
Counter = Callable[[Mapping[str, np.ndarray], np.ndarray], int]
ANNEFTCS_VARIANTS: dict[str, tuple[dict[str, Any], Counter, int]] = {
    # the leak shrinks W on every adapting step
    "leakage sigma": ({"leakage": "sigma", "leakage_gain": 2.0}, lambda r, a: int(a.sum()), 20_000),
    # keep = max(0, 1 - Ts (1/gamma) nu |s|) clamped at 0, where |s| > 1 / (0.01 0.2 10) = 50 (the spikes)
    "leakage e": (
        {"leakage": "e", "leakage_gain": 10.0}, lambda r, a: int((a & (np.abs(r["s"]) > 50.0)).sum()), 100
    ),
    # saturated, adapting, and u2 held: the clamp stopped the integrator
    "anti_windup conditional": (
        {"anti_windup": "conditional", "u_max": 5.0},
        lambda r, a: int((a & (r["saturated"] == 1) & (r["u2_next"] == r["u2"])).sum()),
        1000,
    ),
    "anti_windup back_calculation": (
        {"anti_windup": "back_calculation", "anti_windup_time": 0.05, "u_max": 5.0},
        lambda r, a: int((a & (r["saturated"] == 1)).sum()),
        1000,
    ),
    "sign true": ({"sign": "true"}, lambda r, a: int((a & (r["s"] != 0.0)).sum()), 20_000),
    "integrator off": ({"integrator": False}, lambda r, a: int((r["u2_next"] == 0.0).sum()), 30_000),
    # ||W|| projected onto the bound
    "weight_bound": (
        {"weight_bound": 0.05},
        lambda r, a: int(np.isclose(np.sqrt((r["weights"] ** 2).sum(axis=1)), 0.05, rtol=1e-12, atol=0).sum()),
        1000,
    ),
}


@pytest.mark.parametrize("variant", ANNEFTCS_VARIANTS)
def test_anneftcs_option_variant_is_bit_identical_over_30000_random_steps(
    core: Core, sec52: Scenario, variant: str
) -> None:
    overrides, exercised, least = ANNEFTCS_VARIANTS[variant]
    params = _anneftcs_params(sec52, **overrides)
    seed = sum(map(ord, variant))  # a sequence of its own, the same every run
    inp, c = _back_to_back(Anneftcs(params), CAnneftcs(core, params), seed, VARIANT_STEPS)
    acted = exercised(c, np.array(inp["adapt"]))
    assert acted >= least, f"{variant}: the option acted on only {acted} steps"


@pytest.mark.parametrize("overrides", [{"sign": "smooth"}, {"u_max": 3.0}], ids=["sign smooth", "u_max 3"])
def test_ismc_option_variant_is_bit_identical_over_100000_random_steps(
    core: Core, sec51: Scenario, overrides: dict[str, Any]
) -> None:
    params = _ismc_params(sec51, **overrides)
    _, c = _back_to_back(Ismc(params), CIsmc(core, params), 7, STEPS)
    if "u_max" in overrides:
        assert int(c["saturated"].sum()) >= 1000


# ---- the step's other contracts -------------------------------------------------------------


def test_a_saved_state_restored_continues_bit_identically_and_a_python_state_loads(core: Core, sec52: Scenario) -> None:
    inp, _ = _drive(sec52.build_controller("anneftcs"), 3, 3000)
    first, rest = {k: v[:2000] for k, v in inp.items()}, {k: v[2000:] for k, v in inp.items()}
    c = CAnneftcs.from_scenario(core, "paper_sec5_2")
    c.run(**first)
    saved = c.raw_state  # the firmware's save: a struct copy
    once = _c_run(c, rest)
    c.raw_state = saved
    again = _c_run(c, rest)
    _assert_bit_identical(once, again)
    # firmware_model's immutable state, loaded into the C controller, continues as firmware_model does
    py = sec52.build_controller("anneftcs")
    _python_run(py, first)
    c.state = py.state
    assert c.raw_state == saved
    _assert_bit_identical(_python_run(py, rest), _c_run(c, rest))


def test_model_check_names_the_same_function_as_model_error_for_every_kind_of_value(core: Core) -> None:
    values = (1.0, -2.5, 0.0, -0.0, math.inf, -math.inf, math.nan)
    for g in values:
        for q in values:
            status = core.lib.fw_model_check(g, q)
            usable = g * 0.0 == q * 0.0 != q  # the Python model's test
            assert (status == binding.FW_OK) is usable, (g, q)
            if not usable:
                err = ModelError.unusable(SYSTEM_21, 0.0, 0.0, g, q)
                expected = binding.FW_ERR_Q_ZERO if "non-zero" in err.cause else STATUS_OF[err.function]
                assert status == expected, (g, q, err)


@pytest.mark.parametrize("make", [CAnneftcs.from_scenario, CIsmc.from_scenario], ids=["anneftcs", "ismc"])
def test_periods_below_1_are_refused_and_an_unusable_state_changes_nothing(core: Core, make: Any) -> None:
    ctrl = make(core, "paper_sec5_2")
    ctrl.step(0.5, -0.2)
    before, diag = ctrl.raw_state, ctrl.diagnostics
    with pytest.raises(ValueError, match="periods"):
        ctrl.step(0.5, -0.2, periods=0)
    with pytest.raises(ModelError) as err:
        ctrl.step(1000.0, 0.0)  # e^800 overflows: G is not finite
    assert err.value.function == "G" and err.value.model == "system21"
    assert ctrl.raw_state == before and ctrl.diagnostics == diag


# ---- along the paper's closed loops --------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _WithController(Scenario):
    """The scenario with a controller of our making in firmware_model's place."""

    make: Callable[[str], Any] | None = None

    def build_controller(self, name: str | None = None) -> Any:
        assert self.make is not None
        return self.make(name or self.controller)


def _with(scenario: Scenario, make: Callable[[str], Any]) -> Scenario:
    fields = {f.name: getattr(scenario, f.name) for f in dataclasses.fields(Scenario)}
    return _WithController(**fields, make=make)


@pytest.mark.parametrize(
    ("config", "controller", "steps", "wrapper"),
    [
        ("paper_sec5_2", "anneftcs", 3000, CAnneftcs),
        ("paper_sec5_1_ismc", "ismc", 2000, CIsmc),
        ("tuned_sec5_2", "anneftcs", 3000, CAnneftcs),  # sigma-modification in the loop
    ],
    ids=["anneftcs sec5_2", "ismc sec5_1", "anneftcs tuned"],
)
def test_the_closed_loop_with_the_c_controller_is_bit_identical_at_every_step(
    core: Core, config: str, controller: str, steps: int, wrapper: Any
) -> None:
    scenario = load_scenario(config)
    made: list[Any] = []

    def make(name: str) -> Any:
        assert name == controller
        made.append(wrapper.from_scenario(core, config))
        return made[-1]

    py = simulate(scenario, controller)
    c = simulate(_with(scenario, make), controller)
    assert len(made) == 1 and isinstance(made[0], wrapper)  # the loop ran the C controller
    assert len(py.data["u"]) == len(c.data["u"]) == steps
    identical = int((_bits(py.data["u"]) == _bits(c.data["u"])).sum())
    assert identical == steps
    for column in COLUMNS:  # the plant's state, the fault and every diagnostic, too
        assert np.array_equal(_bits(py.data[column]), _bits(c.data[column])), column


def test_the_binding_mirrors_the_libraries_structs(core: Core) -> None:
    sizes = [core.lib.fw_struct_size(i) for i in range(8)]
    assert sizes[0] == ctypes.sizeof(core.AnneftcsParams) and sizes[1] == ctypes.sizeof(core.AnneftcsState)
    assert sizes[1] == 8 * 64 + 4 * 8 + 8  # the weights, u2, d_hat, prev_x1, prev_x2, has_prev (padded)
    assert core.lib.fw_struct_size(8) == 0
