"""``hil sweep``: a parameter study, many offline runs over a grid or a Monte Carlo, one table."""

from __future__ import annotations

import argparse
import os

from hil.campaign.grid import DISTRIBUTIONS, GRID_FORMS
from hil.cli.common import CONFIG_HELP

DESCRIPTION = """\
Run a scenario many times offline (as 'hil sim' does) with scenario keys set to other
values, in parallel, and collect one row per run into DIR/results.parquet and
DIR/results.csv: run_id, the parameters, seed, error, passed, judged and not_judged (the
criteria counts: a run judged on 1 of 6 passes as one on all 6), every phase-table metric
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


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="parameter study: many offline runs over a grid or Monte Carlo, one results table",
        description=DESCRIPTION,
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", help=CONFIG_HELP)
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
    p.add_argument(
        "--firmware", choices=("sil", "pil"),
        help="run each case in the loop against the C firmware, in lockstep (hil run --firmware): sil a host "
        "program, pil an emulated Cortex-M7 board of its own per case, on the local workers or the Dask "
        "workers (which then need a hil checkout, the compiler and QEMU). The keys swept must leave the "
        "firmware's parameters as generated (plant.*, fault.*, run.duration, criteria.*); PIL rows also "
        "carry instructions_min, _median, _max",
    )  # fmt: skip
    p.set_defaults(func=command)




def command(args: argparse.Namespace) -> int:
    from hil.campaign.sweep import main  # numpy, the pool and the table only once a sweep runs

    return main(args)
