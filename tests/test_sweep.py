"""`hil sweep`: grid, Monte Carlo, resume, errors, and the same table from a real Dask cluster."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq  # a required test dependency (pyproject's test extra): missing, it fails
import pytest

from hil.campaign.grid import run_seeds
from hil.campaign.results import JOURNAL
from hil.cli import main
from hil.scenario.config import scenario_from_dict
from hil.scenario.criteria import evaluate, phase_table
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS, ROOT

K = "controller.anneftcs.k"
LR = "controller.anneftcs.learning_rate"
GRID = [f"{K}=[5,10,14]", f"{LR}=[0.1,1,5]"]
TIMING = ("elapsed", "elapsed_simulate")

# The Sec. 5.2 loop squeezed into 3 s (fault 2 over [1, 2), a sine from 2 s): a run takes
# ~25 ms, and there are three fault phases and two criteria inside the run.
SHORT = (
    (CONFIGS / "paper_sec5_2.toml")
    .read_text()
    .replace("duration = 30.0", "duration = 3.0")
    .replace(
        'profile = "paper_eq22"',
        "[[fault.pieces]]\nkind = 'constant'\nstart = 1.0\nend = 2.0\nvalue = 2.0\n"
        "[[fault.pieces]]\nkind = 'sine'\nstart = 2.0\nend = 3.0\namplitude = 1.0\nperiod = 1.0",
    )
    .split("# Pass criteria")[0]
    + "[[criteria]]\nmetric = 'rms_y'\nstart = 2.2\nend = 3.0\nmax = 0.08\n"
    "[[criteria]]\nmetric = 'max_abs_x2'\nstart = 0.0\nend = 3.0\nmax = 5.0\n"
)


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    path.write_text(SHORT)
    return path


def _table(out: Path) -> list[dict]:
    return pq.read_table(out / "results.parquet").to_pylist()


def _without_timing(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _same(a: list[dict], b: list[dict]) -> bool:
    """Equal rows, nan equal to nan (a metric of an empty window)."""

    def norm(v):
        return "nan" if isinstance(v, float) and np.isnan(v) else v

    return [{k: norm(v) for k, v in r.items()} for r in _without_timing(a)] == [
        {k: norm(v) for k, v in r.items()} for r in _without_timing(b)
    ]


@pytest.fixture(scope="module")
def grid_run(short, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("grid")
    code = main(["sweep", str(short), "--set", GRID[0], "--set", GRID[1], "--workers", "2", "-o", str(out)])
    assert code == 0
    return out


def test_grid_gives_one_row_per_point_with_its_parameters(grid_run):
    rows = _table(grid_run)
    assert len(rows) == 9
    assert [(r[K], r[LR]) for r in rows] == list(itertools.product([5, 10, 14], [0.1, 1.0, 5.0]))
    assert len({r["run_id"] for r in rows}) == 9 and all(r["seed"] is None and r["error"] == "" for r in rows)
    for phase in ("0-1", "1-2", "2-3"):
        for m in ("max_abs_y", "rms_y", "rms_fault_error", "total_variation_u"):
            assert all(np.isfinite(r[f"{m}@{phase}"]) for r in rows)
    for r in rows:  # each criterion's verdict is its measured value against its limit
        assert r["pass:max_abs_x2@0-3<=5"] == (r["max_abs_x2@0-3"] <= 5)
        assert r["pass:rms_y@2.2-3<=0.08"] == (r["rms_y@2.2-3"] <= 0.08)
        assert r["passed"] == (r["pass:max_abs_x2@0-3<=5"] and r["pass:rms_y@2.2-3<=0.08"])
        assert (r["judged"], r["not_judged"]) == (2, 0)
    # a high learning rate overshoots x2; only k=14 with it settles the sine fault within 0.08
    assert [(r[K], r[LR]) for r in rows if not r["pass:max_abs_x2@0-3<=5"]] == [
        (5, 5.0),
        (10, 5.0),
        (14, 5.0),
    ]
    assert [(r[K], r[LR]) for r in rows if r["pass:rms_y@2.2-3<=0.08"]] == [(14, 5.0)]
    assert not any(r["passed"] for r in rows)
    # k changes the loop: the transient at the fault onset shrinks with a larger gain
    onset = {r[K]: r["max_abs_y@1-2"] for r in rows if r[LR] == 1.0}
    assert onset[14] < onset[10] < onset[5]
    # the CSV holds the same numbers as the parquet file
    lines = (grid_run / "results.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert len(lines) == 10
    col = head.index("rms_y@2-3")
    assert [float(line.split(",")[col]) for line in lines[1:]] == [r["rms_y@2-3"] for r in rows]
    figures = sorted(p.name for p in grid_run.glob("*.png"))
    assert figures == ["sweep_rms_y_2.2-3_heatmap.png", "sweep_rms_y_2.2-3_lines.png"]
    assert all((grid_run / f).stat().st_size > 20_000 for f in figures)


def test_a_run_swept_shorter_than_its_windows_judges_none_of_them_and_the_table_and_the_line_say_so(
    short, tmp_path, capsys
):
    out = tmp_path / "cut"
    assert main(["sweep", str(short), "--set", "run.duration=[2.5, 3.0]", "--workers", "1", "--no-plot",
                 "-o", str(out)]) == 0  # fmt: skip
    rows = {r["run.duration"]: r for r in _table(out)}
    # both windows end at 3 s: beyond a 2.5 s run, not judged, so it passes nothing
    assert (rows[2.5]["judged"], rows[2.5]["not_judged"], rows[2.5]["passed"]) == (0, 2, False)
    assert (rows[3.0]["judged"], rows[3.0]["not_judged"]) == (2, 0)
    assert "pass:rms_y@2.2-3<=0.08" not in {k for k, v in rows[2.5].items() if v is not None and v == v}
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("ran 2 in "))
    assert line.endswith(f"; {int(rows[3.0]['passed'])}/2 passed every criterion judged; 1 judged on only some "
                         "of their criteria (columns judged, not_judged)")  # fmt: skip


def test_a_row_is_reproduced_bit_for_bit_by_simulate(grid_run, short):
    row = next(r for r in _table(grid_run) if r[K] == 10 and r[LR] == 5.0)
    doc = tomllib.loads(SHORT)
    doc["controller"]["anneftcs"].update(k=10, learning_rate=5.0)
    sc = scenario_from_dict(short, doc)
    trace = simulate(sc)
    phases = phase_table(trace, sc.fault.phases(sc.duration))
    assert [(p.max_abs_y, p.rms_y, p.total_variation_u) for p in phases] == [
        (row[f"max_abs_y@{a}"], row[f"rms_y@{a}"], row[f"total_variation_u@{a}"])
        for a in ("0-1", "1-2", "2-3")
    ]
    (rms, x2) = evaluate(trace, sc.criteria)
    assert (rms.value, rms.passed) == (row["rms_y@2.2-3"], row["pass:rms_y@2.2-3<=0.08"])
    assert x2.value == row["max_abs_x2@0-3"]


def test_resume_runs_nothing_again_and_a_killed_sweep_only_its_missing_runs(grid_run, short, capsys):
    before = _table(grid_run)
    capsys.readouterr()
    argv = ["sweep", str(short), "--set", GRID[0], "--set", GRID[1], "--workers", "2", "-o", str(grid_run)]
    assert main(argv) == 0
    assert "9 runs, 9 already in" in capsys.readouterr().out
    assert _table(grid_run) == before  # not even the timing columns changed: nothing ran
    # a sweep killed while writing its 6th row: 5 rows and a torn line in the journal
    journal = grid_run / JOURNAL
    lines = journal.read_text().splitlines(keepends=True)
    journal.write_text("".join(lines[:5]) + lines[5][:40])
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "9 runs, 5 already in" in out and "4 to run" in out and "ran 4 in" in out
    assert len(journal.read_text().splitlines()) == 9
    assert _same(_table(grid_run), before)
    # another scenario into the same directory is refused
    other = short.with_name("other.toml")
    other.write_text(SHORT.replace("c1 = 12.0", "c1 = 11.0"))
    assert main([*argv[:1], str(other), *argv[2:]]) == 2
    assert "holds a study of another scenario" in capsys.readouterr().err


def test_monte_carlo_records_a_seed_per_run_and_is_reproducible(short, tmp_path):
    def sweep(out: Path) -> list[dict]:
        argv = ["sweep", str(short), "--set", f"{K}=uniform(5,20)", "--set", f"{LR}=loguniform(0.1,5)",
                "--monte-carlo", "4", "--seed", "11", "--workers", "2", "-o", str(out)]  # fmt: skip
        assert main(argv) == 0
        return _table(out)

    rows = sweep(tmp_path / "a")
    assert len(rows) == 4
    seeds = [r["seed"] for r in rows]
    assert seeds == run_seeds(11, 4) and len(set(seeds)) == 4
    for r in rows:  # each row's values come from its own seed alone
        rng = np.random.default_rng(r["seed"])
        k = rng.uniform(5, 20)
        lr = np.exp(rng.uniform(np.log(0.1), np.log(5)))
        assert (r[K], r[LR]) == (k, lr) and 5 <= k <= 20
    assert len({r["rms_y@2-3"] for r in rows}) == 4
    assert _same(sweep(tmp_path / "b"), rows)
    assert (tmp_path / "a" / "sweep_rms_y_2.2-3_mc.png").stat().st_size > 20_000


@pytest.mark.parametrize(
    ("spec", "said"),
    [
        (f"{K}x=[1,2]", "unknown key 'kx'"),
        ("controller.anneftcs.k=[5,-1]", "bad value for 'k'"),
        ("run.tss=[0.01]", "[run]: unknown key 'tss'"),
        ("plant.no_such_key=[1]", "[plant]: unknown key 'no_such_key'"),
        (f"{K}=uniform(5,20)", "needs --monte-carlo N"),
    ],
)
def test_an_unknown_key_or_bad_value_is_one_line_exit_2_before_anything_runs(
    short, tmp_path, capsys, spec, said
):
    out = tmp_path / "never"
    assert main(["sweep", str(short), "--set", spec, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hil: error: --set ") and said in err
    assert spec.split("=")[0].rsplit(".", 1)[-1] in err
    assert not out.exists()


def test_help_explains_with_an_example():
    p = subprocess.run([sys.executable, "-m", "hil", "sweep", "--help"], capture_output=True, text=True,
                       cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    assert p.returncode == 0
    assert "example:" in p.stdout and "--monte-carlo" in p.stdout and "uniform(a, b)" in p.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def local_dask(tmp_path: Path, workers: int = 2) -> Iterator[str]:
    """A Dask scheduler and ``workers`` worker processes on 127.0.0.1 (one thread each, no
    nanny): the address; all of them stopped after."""
    from distributed import Client  # the test extra's dask[distributed]: missing, the test fails

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [
        subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                         cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ]  # fmt: skip
    try:
        for _ in range(workers):
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                     "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(tmp_path)],
                    env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )
            )  # fmt: skip
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout=5) as c:
                    c.wait_for_workers(workers, timeout=max(1, deadline - time.monotonic()))
                    found = c.scheduler_info()["workers"]
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        assert len(found) == workers and {w["host"] for w in found.values()} == {"127.0.0.1"}
        yield address
    finally:  # the workers first, while the scheduler can still take their goodbye
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_real_dask_cluster_gives_the_same_table_as_the_pool(grid_run, short, tmp_path):
    with local_dask(tmp_path) as address:
        out = tmp_path / "dask"
        argv = ["sweep", str(short), "--set", GRID[0], "--set", GRID[1], "--cluster", address, "-o", str(out)]
        assert main(argv) == 0
        dask_rows, pool_rows = _table(out), _table(grid_run)
        assert len(dask_rows) == 9 and _same(dask_rows, pool_rows)
        assert all(r["elapsed_simulate"] > 0 for r in dask_rows)
        assert json.loads((out / "sweep.json").read_text())["keys"] == [K, LR]
