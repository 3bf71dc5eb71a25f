"""Firmware-model speed: one Anneftcs.step against a plain numpy RBF layer, and the
real-time factor of the offline Sec. 5.2 simulation. Prints medians of repeated runs.

    python benchmarks/bench_firmware.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit
from pathlib import Path

import numpy as np

from firmware_model import Anneftcs, AnneftcsParams
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent


def per_call_us(fn, number: int, repeats: int) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()

    sc = load_scenario(ROOT / "configs" / "paper_sec5_2.toml")
    ctrl = sc.build_controller("anneftcs")
    assert isinstance(ctrl, Anneftcs)
    params: AnneftcsParams = ctrl.params
    centres = np.array(params.rbf.centres)
    lo, hi = np.array(params.rbf.z_min), np.array(params.rbf.z_max)
    inv_s2 = np.array(params.rbf.inv_sigma2)
    w = np.array(ctrl.state.weights)
    z = np.array([0.1, -0.2, 0.3])

    def numpy_rbf() -> float:
        zs = (z - lo) / (hi - lo)
        return float(w @ np.exp(-np.sum((zs - centres) ** 2, axis=1) * inv_s2))

    xs = [(0.01 * np.sin(0.01 * k), 0.02 * np.cos(0.01 * k)) for k in range(1000)]
    xs = [(float(a), float(b)) for a, b in xs]
    it = iter(())

    def step() -> None:
        nonlocal it
        try:
            x1, x2 = next(it)
        except StopIteration:
            it = iter(xs)
            x1, x2 = next(it)
        ctrl.step(x1, x2)

    number = 2000
    t_np = per_call_us(numpy_rbf, number, args.repeats)
    t_step = per_call_us(step, number, args.repeats)

    rtf = []
    for _ in range(max(3, args.repeats // 3)):
        t0 = time.perf_counter()
        simulate(sc, "anneftcs")
        rtf.append(sc.duration / (time.perf_counter() - t0))

    print(f"numpy RBF layer (p={params.rbf.size}), median : {t_np:8.2f} us")
    print(f"Anneftcs.step, median               : {t_step:8.2f} us")
    print(f"ratio step / numpy RBF              : {t_step / t_np:8.2f}  (goal <= 1.5)")
    print(f"hil sim Sec. 5.2 real-time factor   : {statistics.median(rtf):8.0f}x (goal >= 1000x; HIL_NO_NATIVE=1: the Python plant)")


if __name__ == "__main__":
    main()
