"""Flight-recorder costs: the real-time loop's extra compute time per cycle and its wake lateness with logging on
vs off (the writer thread works while the loop sleeps), the wall time a lockstep cycle
gains (where the writer's work has nowhere to hide), replay speed of the 30 s Sec. 5.2 log,
and file size per minute of run.

    python3 benchmarks/bench_log.py [--repeats 5]

Runs go over udp between two processes when run
under tests/netns.sh (as a real run is), else over the in-process virtual bus, where the
plant thread, the loop and the log writer share one interpreter (an upper bound).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from hil.diagnose.replay import replay, scenario_from_log
from hil.links.can.bus import in_private_netns, parse_bus_spec
from hil.log.reader import read_log
from hil.log.recorder import TOPIC_CYCLE, TOPIC_SUMMARY
from hil.log.runlog import open_run_log, recorder_hooks
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"


BUS = "udp" if in_private_netns() else "virtual:bench-log"


def one_run(sc, log: Path | None) -> float:
    rec = open_run_log(sc, log, run_kind="lockstep", bus=BUS) if log else None
    t0 = time.perf_counter()
    outcome, _ = run_hil(
        sc,
        parse_bus_spec(BUS),
        lockstep=True,
        duration=None,
        hooks=recorder_hooks(rec) if rec else None,
    )
    elapsed = time.perf_counter() - t0
    if rec:
        rec.close(summarize(sc, outcome)[2])
    return elapsed / outcome.stats.cycles


def realtime_compute(sc, log: Path | None, duration: float) -> tuple[float, float, float, float]:
    """Median and p99 of the loop's compute time per cycle and of its wake lateness in a
    real-time run."""
    rec = open_run_log(sc, log, run_kind="realtime", bus=BUS) if log else None
    outcome, _ = run_hil(
        sc, parse_bus_spec(BUS), lockstep=False, duration=duration, hooks=recorder_hooks(rec) if rec else None
    )
    if rec:
        rec.close(summarize(sc, outcome)[2])
    c, late = outcome.stats.compute, outcome.stats.lateness
    return c.percentile(50), c.percentile(99), late.percentile(50), late.percentile(99)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rt-seconds", type=float, default=5.0, help="length of each real-time run")
    ap.add_argument("--rt-pairs", type=int, default=3, help="real-time runs with logging off then on")
    args = ap.parse_args()
    sc = load_scenario(SEC52)
    with tempfile.TemporaryDirectory() as d:
        # Interleaved off/on pairs, so that a change in the machine's load hits both alike.
        pairs = [
            (
                realtime_compute(sc, None, args.rt_seconds),
                realtime_compute(sc, Path(d) / f"rt{i}.mcap", args.rt_seconds),
            )
            for i in range(args.rt_pairs)
        ]
        rt_off = tuple(statistics.median(p[0][j] for p in pairs) for j in range(4))
        rt_on = tuple(statistics.median(p[1][j] for p in pairs) for j in range(4))
        off, on = [], []
        for i in range(args.repeats):
            off.append(one_run(sc, None))
            on.append(one_run(sc, Path(d) / f"run{i}.mcap"))
        log = Path(d) / "run0.mcap"
        size = log.stat().st_size
        whole = read_log(log)
        speeds = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            contents = read_log(log, {TOPIC_CYCLE, TOPIC_SUMMARY})
            result = replay(scenario_from_log(contents.attachments, log), contents.cycles)
            speeds.append(sc.duration / (time.perf_counter() - t0))
            assert result.ok
    extra = statistics.median(on) - statistics.median(off)
    rt_extra = rt_on[0] - rt_off[0]
    print(f"bus: {BUS}")
    print(
        f"real time {args.rt_pairs} x {args.rt_seconds:g} s, loop compute per cycle p50 / p99, logging off: "
        f"{rt_off[0] * 1e6:.0f} / {rt_off[1] * 1e6:.0f} us, on: {rt_on[0] * 1e6:.0f} / {rt_on[1] * 1e6:.0f} us"
    )
    print(
        f"real time, wake lateness p50 / p99, logging off: {rt_off[2] * 1e3:.3f} / {rt_off[3] * 1e3:.3f} ms, "
        f"on: {rt_on[2] * 1e3:.3f} / {rt_on[3] * 1e3:.3f} ms   [p99 with the log <= 0.05 ms]"
    )
    print(
        f"extra cost of logging in the real-time loop: {rt_extra * 1e6:.1f} us = "
        f"{100 * rt_extra / sc.ts:.2f} % of Ts   [<= 1 %]"
    )
    print(
        f"lockstep wall time per cycle, logging off / on (median of {args.repeats}): "
        f"{statistics.median(off) * 1e6:.1f} / {statistics.median(on) * 1e6:.1f} us"
    )
    print(
        f"lockstep: writer work per cycle (throughput, not loop latency): {extra * 1e6:.1f} us = "
        f"{100 * extra / sc.ts:.2f} % of Ts"
    )
    print(f"replay (read + re-run) of the 30 s log: {statistics.median(speeds):.0f}x real time   [>= 100x]")
    print(
        f"file size: {size / 1e6:.2f} MB for 30 s = {2 * size / 1e6:.2f} MB per minute "
        f"({len(whole.cycles)} cycles, {len(whole.frames)} frames)"
    )


if __name__ == "__main__":
    main()
