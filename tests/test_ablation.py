"""The ablation study (benchmarks/ablation.py, docs/ablation.md), the chirp fault piece and
the firmware's ``integrator`` option.

The table's numbers are checked against ``hil sim`` of scenario files edited here by hand
(not through the study's own override code), so a wrong override or a stale table shows.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import math
import re
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from firmware_model import SYSTEM_21, Anneftcs, AnneftcsParams, ParamError
from hil.cli import main
from hil.scenario.config import load_scenario
from hil.scenario.faults import profile_from_table
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS, ROOT

ABLATION_MD = ROOT / "docs" / "ablation.md"
SEC52 = CONFIGS / "paper_sec5_2.toml"
CHIRP = ROOT / "benchmarks" / "ablation" / "ablation_chirp.toml"
RAMP = ROOT / "benchmarks" / "ablation" / "ablation_ramp.toml"


@functools.cache
def _bench() -> ModuleType:
    """benchmarks/ablation.py as a module (benchmarks/ is no package)."""
    spec = importlib.util.spec_from_file_location("ablation_bench", ROOT / "benchmarks" / "ablation.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def table_rows(section: str) -> dict[str, list[str]]:
    """The rows (variant -> cells) of the docs/ablation.md table under ``## <section>...``."""
    text = ABLATION_MD.read_text()
    start = text.index(f"\n## {section}")
    block = text[start : text.find("\n## ", start + 1) if "\n## " in text[start + 1 :] else None]
    rows = {}
    for line in block.splitlines():
        if line.startswith("| ") and not line.startswith("| variant"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def hil_sim_phases(path: Path, capsys) -> dict[str, tuple[str, str, str]]:
    """``hil sim``'s printed phase table: span -> (max|y|, RMS y, TV(u)) as printed."""
    main(["sim", str(path)])
    out = capsys.readouterr().out
    found = {}
    for m in re.finditer(r"^\s+(\d+-\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)$", out, re.MULTILINE):
        span, max_y, rms_y, _fault_err, tv = m.groups()
        found[span] = (max_y, rms_y, tv)
    return found


def table_as_phases(cells: list[str], spans: list[str]) -> dict[str, tuple[str, str, str]]:
    n = len(spans)
    return {s: (cells[i], cells[n + i], cells[2 * n + i]) for i, s in enumerate(spans)}


# --- the table against hil sim ------------------------------------------------------------


def test_paper_design_rows_match_hil_sim_of_the_scenario_files(capsys):
    for section, path in (("Sec. 5.2", SEC52), ("Chirp", CHIRP), ("Ramp", RAMP)):
        row = table_rows(section)["paper design"]
        sim = hil_sim_phases(path, capsys)
        assert table_as_phases(row, ["10-20", "20-30"]) == {s: sim[s] for s in ("10-20", "20-30")}


def test_estimator_off_row_of_sec5_2_matches_hil_sim_of_a_hand_edited_file(tmp_path, capsys):
    text = SEC52.read_text()
    edited = text.replace("learning_rate = 0.2 ", "learning_rate = 1e-7 ").replace(
        "seed = 1 ", "seed = 1\nweight_init_max = 0.0 "
    )
    assert edited.count("1e-7") == 1 and "weight_init_max = 0.0" in edited
    off = tmp_path / "sec5_2_estimator_off.toml"
    off.write_text(edited)
    sim = hil_sim_phases(off, capsys)
    row = table_rows("Sec. 5.2")["estimator off"]
    assert table_as_phases(row, ["10-20", "20-30"]) == {s: sim[s] for s in ("10-20", "20-30")}


def test_integrator_off_row_of_sec5_2_matches_hil_sim_of_a_hand_edited_file(tmp_path, capsys):
    edited = SEC52.read_text().replace("seed = 1 ", "integrator = false\nseed = 1 ")
    off = tmp_path / "sec5_2_integrator_off.toml"
    off.write_text(edited)
    sim = hil_sim_phases(off, capsys)
    row = table_rows("Sec. 5.2")["integrator off"]
    assert table_as_phases(row, ["10-20", "20-30"]) == {s: sim[s] for s in ("10-20", "20-30")}


def test_estimator_off_gives_a_larger_max_y_than_on_in_both_sec5_2_fault_phases():
    rows = table_rows("Sec. 5.2")
    on = [float(v) for v in rows["paper design"][:2]]
    off = [float(v) for v in rows["estimator off"][:2]]
    assert on == pytest.approx([0.41155, 0.35720], abs=1e-5)
    assert off == pytest.approx([0.50111, 0.44181], abs=1e-5)
    assert off[0] > 1.2 * on[0] and off[1] > 1.2 * on[1]  # the estimator takes off ~20 %
    # ... and with the retuned estimator (issue 11: k 5, learning rate 5) it is ~5x
    tuned = [float(v) for v in rows["k 5, learning rate 5"][:2]]
    tuned_off = [float(v) for v in rows["k 5, estimator off"][:2]]
    assert tuned == pytest.approx([0.09293, 0.10164], abs=1e-5)
    assert tuned_off[0] > 5 * tuned[0] and tuned_off[1] > 4 * tuned[1]


def test_estimator_off_really_removes_the_network_term():
    bench = _bench()
    shape = bench.SHAPES[1]
    variant = next(v for v in bench.VARIANTS if v.name == "estimator off")
    result = bench.run_variant(shape, variant)
    assert result.max_fhat < 1e-4  # against ~7 for the paper design
    assert table_rows("Sec. 5.2")["estimator off"][-1] == f"{result.max_fhat:.2g}"


def test_study_rows_recomputed_in_process_are_the_committed_ones():
    # docs/ablation.md is current: a few rows of two shapes, run again, print the same.
    bench = _bench()
    for shape, section in ((bench.SHAPES[0], "Sec. 5.1"), (bench.SHAPES[3], "Chirp")):
        rows = table_rows(section)
        for v in bench.VARIANTS:
            if v.name in ("k x2", "sigma x0.5", "integrator off"):
                assert bench.row_cells(bench.run_variant(shape, v)) == rows[v.name]


# --- the chirp piece ------------------------------------------------------------------


def _chirp(**kw):
    piece = {"kind": "chirp", "start": 10.0, "end": 20.0, "amplitude": 1.0, "f0": 0.1, "f1": 0.5, **kw}
    return profile_from_table({"pieces": [piece]})


def test_chirp_is_the_hand_computed_linear_sweep():
    # sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T))), tau = t - 10, T = 10, f0 = 0.1, f1 = 0.5:
    #   tau = 1:   0.1 + 0.4 / 20        = 0.12   -> sin(0.24 pi)
    #   tau = 2.5: 0.25 + 0.4 * 6.25 / 20 = 0.375  -> sin(0.75 pi)  =  sqrt(2)/2
    #   tau = 5:   0.5 + 0.4 * 25 / 20    = 1      -> sin(2 pi)     =  0
    #   tau = 7.5: 0.75 + 0.4 * 56.25/20 = 1.875  -> sin(3.75 pi)  = -sqrt(2)/2
    f = _chirp()
    assert f(9.999) == 0.0 and f(10.0) == 0.0 and f(20.0) == 0.0
    assert f(11.0) == pytest.approx(math.sin(0.24 * math.pi), abs=1e-12)
    assert f(12.5) == pytest.approx(math.sqrt(2) / 2, abs=1e-12)
    assert f(15.0) == pytest.approx(0.0, abs=1e-12)
    assert f(17.5) == pytest.approx(-math.sqrt(2) / 2, abs=1e-12)
    g = _chirp(amplitude=2.0, offset=0.5, phase=math.pi / 2)
    assert g(12.5) == pytest.approx(0.5 + 2.0 * math.cos(0.75 * math.pi), abs=1e-12)
    assert f.phases(30.0) == [(0.0, 10.0), (10.0, 20.0), (20.0, 30.0)]


def test_chirp_frequency_sweeps_linearly_from_f0_to_f1():
    # The instantaneous frequency, from the spacing of zero crossings, is f0 + (f1 - f0) tau / T.
    f = _chirp(f0=0.2, f1=2.0)
    t = np.arange(10.0, 20.0, 1e-4)
    y = np.array([f(v) for v in t])
    crossings = t[1:][np.sign(y[1:]) != np.sign(y[:-1])]
    mid = 0.5 * (crossings[1:] + crossings[:-1])
    freq = 0.5 / np.diff(crossings)  # half a period between crossings
    assert freq == pytest.approx(0.2 + 1.8 * (mid - 10.0) / 10.0, abs=0.01)


def test_the_chirp_scenario_is_continuous_where_its_two_pieces_meet():
    f = load_scenario(CHIRP).fault
    assert f(20.0 - 1e-9) == pytest.approx(0.0, abs=1e-6) and f(20.0) == 0.0
    slope_before = (f(20.0 - 1e-6) - f(20.0 - 2e-6)) / 1e-6
    slope_after = (f(20.0 + 2e-6) - f(20.0 + 1e-6)) / 1e-6
    assert slope_before == pytest.approx(slope_after, rel=1e-3)  # both pi at 0.5 Hz


@pytest.mark.parametrize(
    ("change", "key", "words"),
    [
        ({"f1": None}, "pieces[0].f1", "missing value"),
        ({"f0": -0.1}, "pieces[0].f0", "a frequency >= 0 (Hz)"),
        ({"end": None}, "pieces[0].end", "missing value"),
        ({"end": 5.0}, "pieces[0].end", "a number > start"),
        ({"period": 2.0}, "pieces[0].period", "unknown key"),
        ({"amplitude": "1"}, "pieces[0].amplitude", "bad value"),
    ],
)
def test_chirp_is_validated_like_the_other_pieces(change, key, words):
    piece = {"kind": "chirp", "start": 10.0, "end": 20.0, "amplitude": 1.0, "f0": 0.1, "f1": 0.5}
    piece.update(change)
    piece = {k: v for k, v in piece.items() if v is not None}
    with pytest.raises(ParamError) as exc:
        profile_from_table({"pieces": [piece]})
    assert exc.value.key == key and words in str(exc.value)


# --- the integrator option ------------------------------------------------------------


#: sha256 of the x1, x2, u, s, fhat, u2 columns (float64 bytes) of `hil sim` with ANNEFTCS,
#: taken before the integrator option existed: the default must reproduce them to the bit.
GOLDEN = {
    "paper_sec5_2.toml": "e200978b7a85f6d84fbc845c56bf82eae24d81a8f8055765a6932e94c2932437",
    "paper_sec5_1_ismc.toml": "51d262f506ecf95c23bf9390d7907b0d5554ee0861167fd55cae2c4afedec770",
}


def _digest(trace) -> str:
    h = hashlib.sha256()
    for c in ("x1", "x2", "u", "s", "fhat", "u2"):
        h.update(np.ascontiguousarray(trace[c], dtype=np.float64).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_integrator_default_is_bit_identical_to_before_the_option(name):
    sc = load_scenario(CONFIGS / name)
    assert _digest(simulate(sc, controller="anneftcs")) == GOLDEN[name]


def test_integrator_true_is_the_default_and_false_keeps_u2_at_zero(tmp_path):
    text = SEC52.read_text()
    explicit = tmp_path / "on.toml"
    explicit.write_text(text.replace("seed = 1 ", "integrator = true\nseed = 1 "))
    assert _digest(simulate(load_scenario(explicit))) == GOLDEN["paper_sec5_2.toml"]
    off = tmp_path / "off.toml"
    off.write_text(text.replace("seed = 1 ", "integrator = false\nseed = 1 "))
    trace = simulate(load_scenario(off))
    assert not trace["u2"].any()
    assert np.array_equal(trace["u"], trace["u1"] / SYSTEM_21.Q(0.0, 0.0))  # u = Q^-1 u1 only (Q = 1)


def test_integrator_option_is_a_boolean_and_the_dataclass_defaults_to_on():
    table = dict(load_scenario(SEC52).controller_tables["anneftcs"])
    params = AnneftcsParams.from_table(table, 0.01, SYSTEM_21)
    assert params.integrator is True
    with pytest.raises(ParamError, match="'integrator': expected true or false, got 1"):
        AnneftcsParams.from_table({**table, "integrator": 1}, 0.01, SYSTEM_21)
    ctrl = Anneftcs(AnneftcsParams.from_table({**table, "integrator": False}, 0.01, SYSTEM_21))
    for x in ((1.0, -1.0), (0.9, -1.2), (0.8, -1.1)):
        ctrl.step(*x)
        assert ctrl.state.u2 == 0.0
