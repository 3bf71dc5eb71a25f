"""Bus timestamps on simulated adapter clocks, 60 s real time each, plant and controller as two
processes (issue 17, item 1):

    tests/netns.sh python3 benchmarks/bench_bus_timestamps.py [--seconds 60] [--case N ...]

The four cases of the issue. Each is two processes, as ``hil run`` makes them: the plant
emulator (``hil.nodes.runner.plant_node``) and the controller (``hil.nodes.runner.control``),
each with ``--realtime``'s treatment (SCHED_FIFO where permitted, the controller on CPU 0 and
the plant on CPU 1), over python-can's ``udp_multicast`` in the private namespace. Each side's
bus is wrapped in ``tests/test_bus_timestamps.py``'s ``StampedBus``, so every received frame
carries the stamp a simulated adapter clock gives at its arrival (offset, ppm, a reset of the
time domain, steps, batches of frames sharing a stamp), as PCAN, Kvaser, Vector or IXXAT
adapters do; ``[hil] bus_timestamps`` is the default, ``"auto"``.

Printed per case: cycles, SAFE cycles, plant safe steps while the controller was in RUN (from
the plant's first command on: each safe step's monotonic time in the plant process against the controller's first and last RUN
cycle, the clock both processes share), states skipped, overruns, and each side's estimate
(drift against the truth, steps, offset); the load average before and after. Goal: 0 SAFE,
0 plant safe steps in RUN, <= 3 states skipped, drift within 50 ppm. Exit 1 when a case misses.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.test_bus_timestamps import AdapterClock, StampedBus  # noqa: E402

SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
# (plant adapter, controller adapter, frames per batch): the issue's four cases
CASES = {
    "plant -1000 ppm, controller -500 ppm": (AdapterClock(ppm=-1000.0), AdapterClock(ppm=-500.0), 1),
    "stamps 0.5 s behind": (AdapterClock(ppm=-1000.0, offset=-0.5), AdapterClock(ppm=-500.0, offset=-0.5), 1),
    "reset to 0 with 3-frame batches": (
        AdapterClock(ppm=-1000.0, offset=1.7e9, reset_at=20.0), AdapterClock(ppm=-500.0, reset_at=0.0), 3),
    "stepped back 0.3 s mid-run": (
        AdapterClock(ppm=-1000.0, steps=((30.0, -0.3),)), AdapterClock(ppm=-500.0, steps=((30.5, -0.3),)), 1),
    # Yardsticks, the same two processes: adapters on the host's own clock (--case 4), and no
    # adapter stamps at all, python-can's udp bus with the read time (--case 5): what this
    # machine's late wake-ups cost whatever the stamps do.
    "yardstick: both adapters on the host's clock": (AdapterClock(), AdapterClock(), 1),
    "yardstick: no adapter, the read time": (None, None, 1),
}  # fmt: skip
ISSUE_CASES = 4  # the issue's four; the yardsticks only with --case
PLANT_EXTRA_S = 5.0  # the plant runs this much longer; the parent stops it when the controller ends


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def stamped_link(adapter: AdapterClock | None, batch: int) -> Any:
    import can

    from hil.links.can.bus import UDP_GROUP, bus_keywords, parse_bus_spec
    from hil.links.open import CanLink

    spec = parse_bus_spec("udp")
    kwargs = bus_keywords(spec)
    inner = can.Bus(interface="udp_multicast", channel=kwargs.pop("channel", UDP_GROUP), **kwargs)
    return CanLink.wrap(StampedBus(inner, adapter, batch) if adapter is not None else inner)


def run_plant(case: int, seconds: float, out: Path) -> int:
    """The plant process: every safe step's monotonic time goes to ``out`` (JSON)."""
    from hil.nodes.clock import enable_realtime
    from hil.nodes.runner import install_stop_signals, plant_node, steps_for
    from hil.scenario.config import load_scenario

    adapter, _, batch = list(CASES.values())[case]
    enable_realtime(1 % (os.cpu_count() or 1))
    scenario = load_scenario(SEC52)
    stop = threading.Event()
    install_stop_signals(stop)
    link = stamped_link(adapter, batch)
    node = plant_node(scenario, link, False, steps_for(scenario, seconds + PLANT_EXTRA_S), stop=stop)
    safe_at: list[float] = []
    apply = node._apply  # the benchmark's probe: the time of each safe step

    def timed_apply(u: float) -> None:
        # from the plant's first command on, as the in-process tests count them: before it the
        # safe command is the plant's start, not a stale command
        if node._safe and node.stats.commands > 0:
            safe_at.append(time.monotonic())
        apply(u)

    node._apply = timed_apply  # type: ignore[method-assign]
    print("ready", flush=True)
    try:
        stats = node.run()
    finally:
        link.shutdown()
    out.write_text(json.dumps({
        "safe_at": safe_at, "safe_steps": stats.safe_steps, "steps": stats.steps, "commands": stats.commands,
        "late_p99_ms": stats.lateness.percentile(99) * 1e3, "late_max_ms": stats.lateness.max * 1e3,
        "clock": node.port.timebase.summary(),  # type: ignore[attr-defined]
    }))  # fmt: skip
    return 0


def run_controller(case: int, seconds: float, out: Path) -> int:
    """The controller process: the first and last RUN cycle's monotonic time and the figures."""
    from hil.nodes.runner import control, steps_for
    from hil.scenario.config import load_scenario

    _, adapter, batch = list(CASES.values())[case]
    scenario = load_scenario(SEC52)
    link = stamped_link(adapter, batch)
    run_span: list[float] = []

    def on_cycle(rec: dict[str, Any]) -> None:
        if rec["mode"] == "RUN":
            now = time.monotonic()
            run_span[:] = [run_span[0] if run_span else now, now]

    try:
        outcome = control(scenario, link, False, steps_for(scenario, seconds), threading.Event(), realtime=True,
                          cpu=0, on_cycle=on_cycle)  # fmt: skip
    finally:
        link.shutdown()
    st = outcome.stats
    out.write_text(json.dumps({
        "cycles": st.cycles, "safe_cycles": st.safe_cycles, "skipped_states": st.skipped_states,
        "overruns": st.overruns, "stepped": st.stepped, "run_span": run_span,
        "clock": outcome.port.timebase.summary(),  # type: ignore[attr-defined]
    }))  # fmt: skip
    return 0


def one_case(case: int, seconds: float, tmp: Path) -> dict[str, Any]:
    me = [sys.executable, str(Path(__file__).resolve())]
    pout, cout = tmp / f"plant-{case}.json", tmp / f"controller-{case}.json"
    common = ["--case", str(case), "--seconds", str(seconds)]
    plant = subprocess.Popen(
        [*me, "--role", "plant", "--out", str(pout), *common], stdout=subprocess.PIPE, text=True
    )
    try:
        assert plant.stdout is not None and plant.stdout.readline().strip() == "ready", (
            "the plant did not start"
        )
        subprocess.run([*me, "--role", "controller", "--out", str(cout), *common], check=True,
                       timeout=seconds + 120)  # fmt: skip
    finally:
        plant.send_signal(signal.SIGINT)
        plant.wait(30)
    p, c = json.loads(pout.read_text()), json.loads(cout.read_text())
    first, last = c["run_span"] if c["run_span"] else (0.0, -1.0)
    c["plant_safe_in_run"] = sum(1 for t in p["safe_at"] if first <= t <= last)
    c["plant"] = p
    return c


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="real-time length of each case (default 60)")
    ap.add_argument("--case", type=int, action="append",
                    help="run only case N (0-3 the issue's, 4 the yardstick; repeatable)")  # fmt: skip
    ap.add_argument("--role", choices=("plant", "controller"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "plant":
        return run_plant(args.case[0], args.seconds, args.out)
    if args.role == "controller":
        return run_controller(args.case[0], args.seconds, args.out)
    import tempfile

    ok = True
    names = list(CASES)
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.case or range(ISSUE_CASES):
            plant_clock, controller_clock, _ = CASES[names[case]]
            before, t = loadavg(), time.perf_counter()
            r = one_case(case, args.seconds, Path(tmp))
            wall = time.perf_counter() - t
            good = r["safe_cycles"] == 0 and r["plant_safe_in_run"] == 0 and r["skipped_states"] <= 3
            print(f"{names[case]}: {r['cycles']} cycles, {r['safe_cycles']} SAFE, {r['plant_safe_in_run']} plant "
                  f"safe steps in RUN ({r['plant']['safe_steps']} in all), {r['skipped_states']} states skipped, "
                  f"{r['overruns']} overruns ({wall:.0f} s; load {before} -> {loadavg()}); plant wake lateness "
                  f"p99 {r['plant']['late_p99_ms']:.2f} ms, max {r['plant']['late_max_ms']:.2f} ms")  # fmt: skip
            for who, est, truth in (("controller", r["clock"], controller_clock.ppm if controller_clock else 0.0),
                                    ("plant", r["plant"]["clock"], plant_clock.ppm if plant_clock else 0.0)):  # fmt: skip
                good = good and abs(est["drift_ppm"] - truth) <= 50.0
                print(f"  {who:10s} drift {est['drift_ppm']:+8.1f} ppm (truth {truth:+.0f}), steps {est['steps']}, "
                      f"offset {est['offset_s']:+.6f} s, {est['from_stamps']}/{est['frames']} from stamps, "
                      f"{est['shared_stamps']} shared")  # fmt: skip
            print("  " + ("ok" if good else "NOT MET"), flush=True)
            ok = ok and good
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
