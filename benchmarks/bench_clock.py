"""A plant whose clock is not the controller's, for minutes, real processes over udp:

    tests/netns.sh python3 benchmarks/bench_clock.py [--minutes 10] [--ppm 1000 -1000]

Each run is `hil run` of the Sec. 5.2 scenario in real time with the plant emulator's clock
off by PPM (`--plant-clock-ppm`) and `--realtime`; printed per run: cycles, cycles with a
fresh state, overruns, SAFE cycles, states skipped (replaced before use), state age p50 /
p99 / max, and the wall time. The goal: 0 SAFE cycles, 0 skipped states, state age below Ts.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

from hil.links.can.bus import in_private_netns

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
CYCLES = re.compile(
    r"cycles: (\d+) run, (\d+) with a fresh state, (\d+) overrun \(skipped\), (\d+) in SAFE, "
    r"\d+ commands re-sent, (\d+) states skipped"
)
AGE = re.compile(r"state age:\s+p50 ([\d.]+)\s+p99 ([\d.]+)\s+max ([\d.]+) ms")


def run(minutes: float, ppm: float) -> str:
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(SEC52), "--bus", "udp", "--duration", str(60 * minutes),
         "--plant-clock-ppm", str(ppm), "--realtime", "--no-log", "--allow-skip"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    wall = time.monotonic() - start
    c, a = CYCLES.search(proc.stdout), AGE.search(proc.stdout)
    if c is None or a is None:
        return f"| {ppm:+g} | run failed (exit {proc.returncode}): {proc.stderr.strip()[-200:]} |"
    n, fresh, over, safe, skipped = c.groups()
    return (
        f"| {ppm:+g} | {n} | {fresh} | {over} | {safe} | {skipped} | "
        f"{a.group(1)} / {a.group(2)} / {a.group(3)} ms | {wall:.0f} s |"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--ppm", type=float, nargs="+", default=[1000.0, -1000.0])
    args = p.parse_args()
    if not in_private_netns():
        print("run under tests/netns.sh (udp multicast needs the private namespace)", file=sys.stderr)
        return 2
    print(f"{args.minutes:g} min per run, Ts = 0.01 s, udp, --realtime")
    print("| plant clock [ppm] | cycles | fresh | overruns | SAFE | skipped | state age p50 / p99 / max | wall |")
    print("|---|---|---|---|---|---|---|---|")
    for ppm in args.ppm:
        print(run(args.minutes, ppm), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
