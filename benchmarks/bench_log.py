"""Flight-recorder costs: the loop's extra time per cycle with logging on vs off, replay
speed of the 30 s Sec. 5.2 log, and file size per minute of run.

    python3 benchmarks/bench_log.py [--repeats 5]

The loop cost is measured on lockstep runs over the in-process virtual bus (plant in a
thread), so it includes the writer thread competing for the interpreter: an upper bound.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from hil.bus import parse_bus_spec
from hil.config import load_scenario
from hil.logfile import read_log
from hil.replay import replay, scenario_from_log
from hil.runlog import open_run_log, recorder_hooks
from hil.runner import run_hil, summarize

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"


def one_run(sc, log: Path | None) -> float:
    rec = open_run_log(sc, log, bus="virtual") if log else None
    t0 = time.perf_counter()
    outcome, _ = run_hil(
        sc,
        parse_bus_spec("virtual:bench-log"),
        lockstep=True,
        duration=None,
        hooks=recorder_hooks(rec) if rec else None,
    )
    elapsed = time.perf_counter() - t0
    if rec:
        rec.close(summarize(sc, outcome)[2])
    return elapsed / outcome.stats.cycles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sc = load_scenario(SEC52)
    with tempfile.TemporaryDirectory() as d:
        off, on = [], []
        for i in range(args.repeats):
            off.append(one_run(sc, None))
            on.append(one_run(sc, Path(d) / f"run{i}.mcap"))
        log = Path(d) / "run0.mcap"
        size = log.stat().st_size
        speeds = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            contents = read_log(log)
            result = replay(scenario_from_log(contents.attachments, log), contents.cycles)
            speeds.append(sc.duration / (time.perf_counter() - t0))
            assert result.ok
    extra = statistics.median(on) - statistics.median(off)
    print(
        f"per cycle, logging off / on (median of {args.repeats}): "
        f"{statistics.median(off) * 1e6:.1f} / {statistics.median(on) * 1e6:.1f} us"
    )
    print(
        f"extra cost of logging per cycle: {extra * 1e6:.1f} us = {100 * extra / sc.ts:.2f} % of Ts   [<= 1 %]"
    )
    print(f"replay (read + re-run) of the 30 s log: {statistics.median(speeds):.0f}x real time   [>= 100x]")
    print(
        f"file size: {size / 1e6:.2f} MB for 30 s = {2 * size / 1e6:.2f} MB per minute "
        f"({len(contents.cycles)} cycles, {len(contents.frames)} frames)"
    )


if __name__ == "__main__":
    main()
