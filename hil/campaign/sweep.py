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

from hil.campaign.grid import Param, PlannedRun, parse_set, plan
from hil.errors import UserError

Task = tuple[str, str, dict[str, Any], int | None, str | None]  # ..., seed, firmware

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


def _validated(text: str, path: str, runs: Sequence[PlannedRun], firmware: str | None = None) -> None:
    """Build every planned run's scenario here, first: a key or value the scenario format
    refuses is one line naming it (with ``firmware``: a run the firmware's parameters cannot
    make, e.g. a controller key swept), and no run has started."""
    from hil.campaign.runs import build_scenario

    seen: set[str] = set()
    for r in runs:
        if r.run_id not in seen:
            seen.add(r.run_id)
            sc = build_scenario(text, path, r.overrides)
            if firmware is not None:
                from hil.firmware.program import TARGETS, builtin_name

                try:
                    builtin_name(sc, TARGETS[firmware])
                except UserError as exc:
                    given = ", ".join(f"{k}={v!r}" for k, v in r.overrides.items())
                    raise UserError(f"--set {given}: {exc}") from None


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
    firmware = getattr(args, "firmware", None)
    _validated(text, path, runs, firmware)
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
            **({"firmware": firmware} if firmware is not None else {}),
        },
    )  # fmt: skip
    journal = results.Journal(out)
    ids = [r.run_id for r in runs]
    todo = [r for r in runs if r.run_id not in journal]
    where = f"cluster {args.cluster}" if args.cluster else f"{args.workers or os.cpu_count()} local workers"
    where += f", each run on firmware {firmware} of its own" if firmware is not None else ""
    print(f"sweep: {len(runs)} runs, {len(runs) - len(todo)} already in {out}, {len(todo)} to run on {where}")
    tasks: list[Task] = [(text, path, dict(r.overrides), r.seed, firmware) for r in todo]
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
    partial = sum(1 for r in study if r.get("not_judged"))
    some = f"; {partial} judged on only some of their criteria (columns judged, not_judged)" if partial else ""
    print(f"ran {len(tasks)} in {wall:.2f} s{rate}; {passed}/{len(study)} passed every criterion judged{some}")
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
