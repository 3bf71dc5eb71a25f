"""HIL bridge timing. Run inside the private namespace (udp needs it):

    tests/netns.sh python3 benchmarks/bench_bus.py [--quick] [--khz-seconds 10] [--khz-only] [--lockstep-only]

(a) lockstep real-time factor of the 30 s Sec. 5.2 scenario over udp and virtual, of the loop
    alone (``--lockstep-only``: this row alone) and of ``run_hil`` with the plant's start-up;
(b) a 30 s real-time run at Ts = 0.01 s over udp: wake lateness, compute time, state age,
    overruns and drift, next to a plain ``time.sleep(Ts)`` loop measured in the same run;
(c) the same at Ts = 0.001 s for 10 s (``--khz-seconds``; ``--khz-only``: this row alone, no --realtime,
    followed by the machine's floor: two bare wake-up loops without hil, their pauses over 2 Ts);
each real-time run once as is and once with --realtime (SCHED_FIFO, mlockall, pinned CPUs).
Figures are medians / percentiles of one run each; goals in brackets.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.links.can.bus import in_private_netns, parse_bus_spec
from hil.log.stats import Distribution
from hil.nodes.runner import run_hil
from hil.scenario.config import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"


def ms(d: Distribution) -> str:
    return f"p50 {d.percentile(50) * 1e3:7.3f}  p99 {d.percentile(99) * 1e3:7.3f}  max {d.max * 1e3:7.3f} ms"


def sleep_loop(ts: float, n: int) -> tuple[list[float], float]:
    late = []
    start = time.monotonic()
    for k in range(1, n + 1):
        time.sleep(ts)
        late.append(time.monotonic() - (start + k * ts))
    return late, time.monotonic() - start - n * ts


def lockstep_rtf(bus: str, repeats: int) -> tuple[float, float]:
    """Median real-time factors of ``run_hil`` as called (the plant's start-up included) and of
    its loop alone (from the plant ready to the last cycle: ``ControllerStats.loop_seconds``)."""
    sc = load_scenario(SEC52)
    whole, loop = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        outcome, _ = run_hil(sc, parse_bus_spec(bus), lockstep=True, duration=None)
        whole.append(sc.duration / (time.perf_counter() - t0))
        loop.append(sc.duration / outcome.stats.loop_seconds)
    return statistics.median(whole), statistics.median(loop)


_BARE_LOOP = """
import sys, time
ts, n, spin = float(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
t0, late = time.monotonic(), []
for k in range(1, n + 1):
    deadline = t0 + k * ts
    rest = deadline - time.monotonic() - spin
    if rest > 0:
        time.sleep(rest)
    now = time.monotonic()
    while now < deadline:
        now = time.monotonic()
    late.append(now - deadline)
print(max(late), sum(x > 2 * ts for x in late))
"""


def machine_floor(ts: float, duration: float) -> None:
    """What the machine itself does to two bare Python loops (no hil, no bus): each wakes at
    every k Ts as the nodes do (a sleep, then a spin of Ts / 5), in two processes at once. A
    wake-up over 2 Ts late is a pause after which the newest state of a node that woke there
    would be over 3 Ts old: the watchdog's age, the cause of SAFE cycles. Printed beside the
    run, so that a SAFE figure can be read against what no loop of this interpreter avoids."""
    n = round(duration / ts)
    cmd = [sys.executable, "-c", _BARE_LOOP, repr(ts), str(n), repr(min(0.0005, ts / 5))]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    figures = [p.communicate()[0].split() for p in procs]
    worst = ", ".join(f"max {float(m) * 1e3:.2f} ms, {c} over 2 Ts" for m, c in figures)
    print(f"   machine floor       : two bare wake-up loops at once, {duration:g} s: {worst}")


def realtime(ts: float, duration: float, rt: bool = False) -> None:
    text = SEC52.read_text().replace("ts = 0.01 ", f"ts = {ts!r} ")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"rt_{ts}.toml"
        path.write_text(text)
        sc = load_scenario(path)
        n = round(duration / ts)
        ends: dict[str, dict] = {}  # the first and the last cycle record (the run keeps none)

        def keep_ends(r: dict) -> None:
            ends.setdefault("first", r)
            ends["last"] = r

        outcome, _ = run_hil(
            sc,
            parse_bus_spec("udp"),
            lockstep=False,
            duration=duration,
            realtime=rt,
            cpu=0 if rt else None,
            hooks={"on_cycle": keep_ends},
        )
    st = outcome.stats
    first, last = ends["first"], ends["last"]
    drift = (last["wake"] - first["wake"]) - (last["cycle"] - first["cycle"]) * ts
    late, sleep_drift = sleep_loop(ts, n)
    mode = "SCHED_FIFO, controller on CPU 0, plant on CPU 1" if rt else "SCHED_OTHER"
    print(f"-- real time, Ts = {ts * 1e3:g} ms, {duration:g} s over udp ({n} cycles), {mode}")
    print(f"   hil loop lateness   : {ms(st.lateness)}   [p99 <= {0.02 * ts * 1e3:.3f} ms]")
    print(f"   sleep(Ts) loop      : {ms(Distribution.of(late))}")
    print(f"   compute time        : {ms(st.compute)}")
    print(f"   state age           : {ms(st.state_age)}")
    print(
        f"   overruns            : {st.overruns} ({100 * st.overruns / n:.3f} %)   cycles run {st.cycles}, "
        f"with fresh state {st.stepped}, {st.safe_cycles} in SAFE, {st.skipped_states} states skipped"
    )
    print(f"   drift hil / sleep   : {drift * 1e6:.3f} us / {sleep_drift * 1e3:.1f} ms over the run")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter real-time runs (5 s and 2 s)")
    ap.add_argument("--khz-seconds", type=float, default=10.0, help="length of the Ts = 1 ms runs (the goal: 60)")
    ap.add_argument("--khz-only", action="store_true", help="only (c), without --realtime unless given: the 1 kHz goal's row")
    ap.add_argument("--realtime", action="store_true", help="with --khz-only: the run with --realtime")
    ap.add_argument("--lockstep-only", action="store_true", help="only (a), the lockstep factors")
    ap.add_argument("--lockstep-repeats", type=int, default=3, metavar="N", help="runs per bus for (a) (medians)")
    args = ap.parse_args()
    if not in_private_netns():
        raise SystemExit("run me under tests/netns.sh (udp multicast needs the private namespace)")
    khz = 2.0 if args.quick else args.khz_seconds
    if args.khz_only:
        realtime(0.001, khz, args.realtime)
        machine_floor(0.001, khz)
        return
    for bus in ("udp", "virtual:bench"):
        whole, loop = lockstep_rtf(bus, args.lockstep_repeats)
        print(f"(a) lockstep 30 s Sec. 5.2 over {bus}, real-time factor: loop alone {loop:.0f}x   [>= 50x]; "
              f"run_hil with the plant's start-up {whole:.0f}x")  # fmt: skip
    if args.lockstep_only:
        return
    for rt in (False, True):
        realtime(0.01, 5.0 if args.quick else 30.0, rt)
        realtime(0.001, khz, rt)


if __name__ == "__main__":
    main()
