"""Bus timestamps on simulated adapter clocks, 60 s real time each (issue 17, item 1):

    tests/netns.sh python3 benchmarks/bench_bus_timestamps.py [--seconds 60]

The four cases of the issue, each a real-time run of the controller (``hil.nodes.runner.control``)
and the plant emulator (``plant_node``) on in-process python-can buses whose stamps come from
a simulated adapter clock (``tests/test_bus_timestamps.py``: ``StampedBus``, ``realtime_loop``;
the suite runs them on a simulated clock, and one 10 s case in real time). Printed per case:
cycles, SAFE cycles, plant safe steps while the controller ran, states skipped, overruns,
and each side's estimate (drift against the truth, steps, offset). Goal: 0, 0, <= 3, drift
within 50 ppm.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.test_bus_timestamps import AdapterClock, realtime_loop  # noqa: E402

CASES = {
    "plant -1000 ppm, controller -500 ppm": (AdapterClock(ppm=-1000.0), AdapterClock(ppm=-500.0), 1),
    "stamps 0.5 s behind": (AdapterClock(ppm=-1000.0, offset=-0.5), AdapterClock(ppm=-500.0, offset=-0.5), 1),
    "reset to 0 with 3-frame batches": (
        AdapterClock(ppm=-1000.0, offset=1.7e9, reset_at=20.0), AdapterClock(ppm=-500.0, reset_at=0.0), 3),
    "stepped back 0.3 s mid-run": (
        AdapterClock(ppm=-1000.0, steps=((30.0, -0.3),)), AdapterClock(ppm=-500.0, steps=((30.5, -0.3),)), 1),
}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    ok = True
    for i, (name, (plant, controller, batch)) in enumerate(CASES.items()):
        t = time.perf_counter()
        r = realtime_loop(plant, controller, args.seconds, batch=batch, channel=f"bench-tb-{i}")
        wall = time.perf_counter() - t
        good = r["safe_cycles"] == 0 and r["plant_safe_in_run"] == 0 and r["skipped_states"] <= 3
        print(f"{name}: {r['cycles']} cycles, {r['safe_cycles']} SAFE, {r['plant_safe_in_run']} plant safe "
              f"steps in RUN, {r['skipped_states']} states skipped, {r['overruns']} overruns ({wall:.0f} s)")  # fmt: skip
        for who, truth in (("controller", controller.ppm), ("plant", plant.ppm)):
            est = r[f"{who}_clock"]
            good = good and abs(est["drift_ppm"] - truth) <= 50.0
            print(f"  {who:10s} drift {est['drift_ppm']:+8.1f} ppm (truth {truth:+.0f}), steps {est['steps']}, "
                  f"offset {est['offset_s']:+.6f} s, {est['from_stamps']}/{est['frames']} from stamps, "
                  f"{est['shared_stamps']} shared")  # fmt: skip
        print("  " + ("ok" if good else "NOT MET"))
        ok = ok and good
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
