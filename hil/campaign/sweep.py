"""``hil sweep``: run a parameter study of a scenario in parallel, into one results table.

Order of work: read every ``--set``, plan the runs, validate every planned run's scenario
(a wrong key or value is one line, exit 2, before anything runs), skip the runs the
journal of ``-o DIR`` already holds, run the rest on a local process pool or a Dask
cluster, append each row as it arrives, then write the table and the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from hil.campaign.grid import DISTRIBUTIONS, GRID_FORMS, Param, PlannedRun, parse_set, plan
from hil.errors import UserError

Task = tuple[str, str, dict[str, Any], int | None]

DESCRIPTION = """\
Run a scenario many times offline (as 'hil sim' does) with scenario keys set to other
values, in parallel, and collect one row per run into DIR/results.parquet and
DIR/results.csv: run_id, the parameters, seed, error, passed, every phase-table metric
per fault phase (max_abs_y@10-20, rms_y@..., rms_fault_error@..., total_variation_u@...),
every criterion's measured value (max_abs_y@8-10, rms_y@22-30, ...) and verdict
(pass:rms_y@22-30<=0.08), and the time taken (elapsed, elapsed_simulate).

KEY is any scenario key in dotted form: controller.anneftcs.k, run.ts, run.duration,
fault.profile, criteria.0.max (a number indexes [[criteria]]), hil.e2e.max_delta, ...
Each value is put into the parsed file and the scenario is validated again, so an unknown
key or a bad value is one error line (exit 2) before anything runs.

VALUES: a TOML list [5, 10, 14] (strings quoted: ["anneftcs", "ismc"]; a list value
inside the list: [[1, -1], [0.5, 0]]), one value, range(start, stop, step) (stop
excluded), or linspace(start, stop, n) (stop included). Several --set give the cartesian
grid. With --monte-carlo N a key may be a distribution: uniform(a, b), loguniform(a, b),
normal(mean, sd), randint(a, b) (both ends included) or choice([v1, v2]); N seeds are
spawned from --seed (numpy SeedSequence), each run records its own seed and its values
are drawn from numpy.random.default_rng(seed), so any row can be redone alone. Every grid
point gets the same N seeds.

Rows are appended to DIR/runs.jsonl as runs finish: a killed or interrupted sweep keeps
them, and running the same command again runs only what is missing (same parameters and
seed). Figures of one metric (--metric) go into DIR: against the first key with a line per
value of the second, a heat map of the first two keys, or for a Monte Carlo a scatter
against each sampled key and a histogram.
"""

EXAMPLE = """\
example:
  hil sweep paper_sec5_2 --set controller.anneftcs.k=[5,10,15,20] \\
      --set controller.anneftcs.learning_rate=[0.1,0.2,0.5,1] -o study_k_lr
  hil sweep paper_sec5_2 --set controller.anneftcs.k=uniform(10,20) \\
      --set controller.anneftcs.seed=randint(0,1000000) --monte-carlo 200 --seed 7 -o mc
  hil sweep paper_sec5_2 --set run.ts=[0.005,0.01,0.02] --cluster tcp://10.0.0.5:8786 -o ts

Exit codes: 0 every run done, 1 a run raised an error (its row says which), 2 usage or
configuration error, 130 interrupted (finished rows kept). A failed criterion is a result
of the study (pass:... and passed columns), not an error.
"""


def add_parser(sub: Any, config_help: str) -> argparse.ArgumentParser:
    """The ``sweep`` subcommand; ``cli.py`` only calls this."""
    p = sub.add_parser(
        "sweep",
        help="parameter study: many offline runs over a grid or Monte Carlo, one results table",
        description=DESCRIPTION,
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", help=config_help)
    p.add_argument(
        "--set", dest="sets", action="append", required=True, metavar="KEY=VALUES",
        help=f"a scenario key and its values (a list, {', '.join(GRID_FORMS)}, or with --monte-carlo "
        f"one of {', '.join(DISTRIBUTIONS)}); repeat for a grid",
    )  # fmt: skip
    p.add_argument("--monte-carlo", type=int, metavar="N", help="N seeded samples of the distribution keys")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed of --monte-carlo (default 0)")
    p.add_argument(
        "--workers", type=int, metavar="N",
        help=f"local worker processes (default: the CPU count, here {os.cpu_count()})",
    )  # fmt: skip
    p.add_argument(
        "--cluster", metavar="tcp://HOST:8786",
        help="run on the Dask distributed scheduler at this address instead (its workers need hil)",
    )  # fmt: skip
    p.add_argument(
        "-o", "--out", required=True, metavar="DIR", help="directory of the table, journal and figures"
    )
    p.add_argument(
        "--metric", metavar="COLUMN",
        help="the column the figures show (default: the last rms_y column, e.g. rms_y@22-30)",
    )  # fmt: skip
    p.add_argument("--no-plot", action="store_true", help="write no figures")
    p.set_defaults(func=main)
    return p


class Progress:
    """Runs done/total, rate and ETA on one stderr line (only on a terminal, like ProgressBar)."""

    def __init__(self, total: int, stream: Any = None):
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.done = 0

    def step(self) -> None:
        self.done += 1
        if not self.tty or self.total <= 0:
            return
        spent = time.monotonic() - self.start
        eta = spent / self.done * (self.total - self.done)
        filled = 30 * self.done // self.total
        bar = "#" * filled + "." * (30 - filled)
        self.stream.write(
            f"\rsweep [{bar}] {self.done}/{self.total} {self.done / max(spent, 1e-9):.1f} runs/s "
            f"ETA {int(eta) // 60}:{int(eta) % 60:02d} "
        )
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_local(tasks: Sequence[Task], workers: int) -> Iterator[dict[str, Any]]:
    """Rows of ``tasks`` from a local process pool, as they complete.

    On an interrupt the queued runs are cancelled at once (not waited for), so Ctrl-C stops
    the sweep after the runs in flight.
    """
    from hil.campaign.runs import run_one

    pool = ProcessPoolExecutor(max_workers=workers)
    try:
        futures = [pool.submit(run_one, *t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def run_dask(tasks: Sequence[Task], address: str) -> Iterator[dict[str, Any]]:
    """Rows of ``tasks`` computed on the Dask cluster at ``address``, as they complete."""
    from hil.campaign.runs import run_one

    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise UserError("--cluster needs dask[distributed]: pip install 'hil[sweep]'") from None
    try:
        client = Client(address, timeout=15)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--cluster {address}: cannot connect to the scheduler ({exc})") from None
    try:
        if not client.scheduler_info().get("workers"):
            print(f"hil: notice: --cluster {address}: no workers yet; waiting for some", file=sys.stderr)
        futures = [client.submit(run_one, *t, pure=False) for t in tasks]
        for f in dask_completed(futures):
            try:
                yield f.result()
            except Exception as exc:  # run_one records its own failures: this is the cluster's
                raise UserError(
                    f"--cluster {address}: a task failed on a worker ({type(exc).__name__}: {exc})"
                ) from None
    finally:
        client.close()


def _validated(text: str, path: str, runs: Sequence[PlannedRun]) -> None:
    """Build every planned run's scenario here, first: a key or value the scenario format
    refuses is one line naming it, and no run has started."""
    from hil.campaign.runs import build_scenario

    seen: set[str] = set()
    for r in runs:
        if r.run_id not in seen:
            seen.add(r.run_id)
            build_scenario(text, path, r.overrides)


def main(args: argparse.Namespace, on_row: Callable[[dict[str, Any]], None] | None = None) -> int:
    """The ``hil sweep`` command; ``on_row`` sees each new row (tests, benchmarks)."""
    from hil.campaign import results
    from hil.scenario.config import load_scenario, scenario_file

    if args.monte_carlo is not None and args.monte_carlo < 1:
        raise UserError(f"--monte-carlo {args.monte_carlo}: expected a number of runs >= 1")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: expected a number of processes >= 1")
    if args.cluster and args.workers:
        raise UserError("--workers is for the local pool; --cluster runs on the cluster's workers")
    params: list[Param] = [parse_set(s) for s in args.sets]
    base = load_scenario(args.config)  # the file itself is valid, before any --set
    path = str(scenario_file(args.config))
    text = base.text.decode("utf-8")
    runs = plan(params, args.monte_carlo, args.seed)
    _validated(text, path, runs)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"-o {out}: is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"-o {out}: cannot create directory: {exc.strerror or exc}") from None
    keys = [p.key for p in params]
    results.check_manifest(
        out,
        {
            "config": path, "scenario_sha256": results.scenario_digest(text), "keys": keys,
            "sets": list(args.sets), "monte_carlo": args.monte_carlo, "seed": args.seed,
        },
    )  # fmt: skip
    journal = results.Journal(out)
    ids = [r.run_id for r in runs]
    todo = [r for r in runs if r.run_id not in journal]
    where = f"cluster {args.cluster}" if args.cluster else f"{args.workers or os.cpu_count()} local workers"
    print(f"sweep: {len(runs)} runs, {len(runs) - len(todo)} already in {out}, {len(todo)} to run on {where}")
    tasks: list[Task] = [(text, path, dict(r.overrides), r.seed) for r in todo]
    progress = Progress(len(tasks))
    started = time.perf_counter()
    try:
        if tasks:
            rows = (
                run_dask(tasks, args.cluster)
                if args.cluster
                else run_local(tasks, args.workers or os.cpu_count() or 1)
            )
            for row in rows:
                journal.append(row)
                progress.step()
                if on_row is not None:
                    on_row(row)
    finally:
        journal.close()
        table = results.ordered_rows(journal, ids)
        csv_path, pq_path = results.write_table(out, table, keys)
    wall = time.perf_counter() - started
    study = [journal.rows[i] for i in dict.fromkeys(ids) if i in journal.rows]
    errors = [r for r in study if r.get("error")]
    passed = sum(1 for r in study if r.get("passed"))
    rate = f", {len(tasks) / wall:.2f} runs/s" if tasks and wall > 0 else ""
    print(f"ran {len(tasks)} in {wall:.2f} s{rate}; {passed}/{len(study)} passed every criterion")
    if errors:
        print(f"{len(errors)} runs raised an error, e.g. run {errors[0]['run_id']}: {errors[0]['error']}")
    print(f"wrote {csv_path} and {pq_path.name} ({len(table)} rows)")
    if not args.no_plot and study:
        from hil.campaign.figures import plot_study

        metric = args.metric or _default_metric(study)
        if not any(metric in r for r in study):
            raise UserError(f"--metric {metric}: no such column; e.g. {', '.join(_metric_names(study)[:6])}")
        grid_keys = [p.key for p in params if p.distribution is None]
        sampled = [p.key for p in params if p.distribution is not None]
        for fig in plot_study(study, grid_keys, sampled, metric, out, title=Path(path).name):
            print(f"wrote {fig}")
    return 1 if errors else 0


def _default_metric(rows: Sequence[dict[str, Any]]) -> str:
    """rms_y of the last fault phase (of the first run that has one): the error under the
    final fault, which most studies are about."""
    for row in rows:
        phases = [c for c in row if c.startswith("rms_y@")]
        if phases:
            return phases[-1]
    return "rms_y"


def _metric_names(rows: Sequence[dict[str, Any]]) -> list[str]:
    return [c for c in rows[0] if "@" in c and not c.startswith("pass:")]
