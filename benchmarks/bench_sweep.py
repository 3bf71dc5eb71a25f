"""Throughput of ``hil sweep``: a Monte Carlo of the 30 s Sec. 5.2 scenario.

    python3 benchmarks/bench_sweep.py [--runs 40]      # --runs 1000 for the full figure

The study draws k ~ uniform(10, 20) and 1/gamma ~ loguniform(0.1, 1) for each run. It is
run three times from scratch, each as the ``hil sweep`` command (planning, validation of
every run, the pool or cluster, the journal, the table; no figures): on 1 local worker, on
2, and through a Dask scheduler with two local worker processes (started here, on
127.0.0.1 only). Prints runs per second, the speed-up of 2 workers over 1 (goal >= 1.8x on
2 cores), and the overhead per run: the 1-worker wall time per run beyond the run's own
simulation time (``elapsed_simulate``), in % of the latter (goal <= 5 %). No asserts: the
figures depend on the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.cli import main as hil  # noqa: E402

SETS = ["controller.anneftcs.k=uniform(10,20)", "controller.anneftcs.learning_rate=loguniform(0.1,1)"]


def sweep(out: Path, runs: int, *extra: str) -> tuple[float, float, list[dict]]:
    """Wall time of one ``hil sweep``, its time from dispatch to the last row, and its rows."""
    import pyarrow.parquet as pq

    argv = ["sweep", "paper_sec5_2", *(a for s in SETS for a in ("--set", s)), "--monte-carlo", str(runs),
            "--seed", "1", "--no-plot", "-o", str(out), *extra]  # fmt: skip
    t0 = time.perf_counter()
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        code = hil(argv)
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"hil sweep exited {code}")
    ran = next(line for line in said.getvalue().splitlines() if line.startswith("ran "))
    return wall, float(ran.split()[3]), pq.read_table(out / "results.parquet").to_pylist()


BASELINE = """
import sys, time
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
sc = load_scenario("paper_sec5_2")
simulate(sc)
t = time.perf_counter()
for _ in range(int(sys.argv[1])):
    simulate(sc)
print(time.perf_counter() - t)
"""


def machine_speedup(m: int = 8) -> float:
    """The speed-up this machine gives now to 2 plain processes simulating (no hil sweep):
    the most a 2-worker sweep can reach while other programs share the cores."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def start() -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-c", BASELINE, str(m)], env=env, stdout=subprocess.PIPE, text=True
        )

    one = float(start().communicate()[0])
    pair = [start(), start()]
    two = max(float(p.communicate()[0]) for p in pair)
    return 2 * one / two


@contextlib.contextmanager
def local_cluster(workdir: Path, n: int = 2):
    """A Dask scheduler and ``n`` single-threaded worker processes on 127.0.0.1."""
    from distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    quiet = {"env": env, "cwd": workdir, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], **quiet)]  # fmt: skip
    try:
        for _ in range(n):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                           "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                           "--no-dashboard", "--local-directory", str(workdir)], **quiet))  # fmt: skip
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout=5) as c:
                    c.wait_for_workers(n, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        yield address
    finally:  # the workers first, while the scheduler can still take their goodbye
        for p in procs[::-1]:
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=40, help="Monte Carlo runs per configuration (default 40)")
    ap.add_argument("--no-dask", action="store_true", help="leave out the Dask cluster")
    args = ap.parse_args()
    n = args.runs
    print(f"Monte Carlo of paper_sec5_2 (30 s, 3000 samples), {n} runs; {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ideal = machine_speedup()
        wall1, ran1, rows1 = sweep(tmp / "w1", n, "--workers", "1")
        wall2, _, rows2 = sweep(tmp / "w2", n, "--workers", "2")
        sim = statistics.mean(r["elapsed_simulate"] for r in rows1)
        task = statistics.mean(r["elapsed"] for r in rows1)
        r1, r2 = n / wall1, n / wall2
        print(f"  1 worker : {wall1:7.2f} s  {r1:6.2f} runs/s")
        print(f"  2 workers: {wall2:7.2f} s  {r2:6.2f} runs/s   speed-up {r2 / r1:.2f}x (goal >= 1.8x on 2 cores;"
              f" 2 plain processes get {ideal:.2f}x on this machine now)")  # fmt: skip
        per_run, steady = wall1 / n, ran1 / n
        print(f"  simulation {sim * 1e3:.1f} ms/run; 1 worker: {steady * 1e3:.1f} ms/run from the first dispatch "
              f"to the last row, overhead {(steady - sim) / sim * 100:.1f} % of the simulation (goal <= 5 %; in "
              f"the task: scenario build, metrics {(task - sim) / sim * 100:.1f} %); whole command with start-up, "
              f"planning, table {per_run * 1e3:.1f} ms/run ({(per_run - sim) / sim * 100:.1f} %)")  # fmt: skip
        same = len(rows1) == len(rows2) and all(
            {k: v for k, v in a.items() if not k.startswith("elapsed")}
            == {k: v for k, v in b.items() if not k.startswith("elapsed")}
            for a, b in zip(rows1, rows2, strict=True)
        )
        print(f"  1- and 2-worker tables identical (but timing): {same}")
        if not args.no_dask:
            with local_cluster(tmp) as address:
                wall_d, _, rows_d = sweep(tmp / "dask", n, "--cluster", address)
            same = all(
                {k: v for k, v in a.items() if not k.startswith("elapsed")}
                == {k: v for k, v in b.items() if not k.startswith("elapsed")}
                for a, b in zip(rows1, rows_d, strict=True)
            )
            print(f"  Dask, 2 local workers: {wall_d:7.2f} s  {n / wall_d:6.2f} runs/s   "
                  f"{n / wall_d / r1:.2f}x of 1 local worker; table identical: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
