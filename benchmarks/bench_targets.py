"""The firmware on its targets: whole ``hil run --firmware sil|pil`` commands of the 30 s Sec. 5.2
scenario in lockstep, timed from the command's start to its exit (interpreter, build check,
QEMU's boot, the run, the log), and PIL in real time. Prints medians over the repeats, the
real-time factor of the whole command and of the loop alone (30 s / wall time; goals: SIL
>= 40x, PIL's whole command >= 3x), whether the commands of each
run were byte-identical to firmware_model (``hil replay``), the instructions per control step
on the M7 and the host's load. No asserts: the figures depend on the machine.

    python3 benchmarks/bench_targets.py [--repeats 3] [--realtime]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.log.reader import read_log  # noqa: E402

ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
DURATION = 30.0


def hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=900)  # fmt: skip


def timed_run(target: str, log: Path, *extra: str) -> tuple[float, str, str]:
    lockstep = ["--lockstep"] if target == "sil" and "--no-lockstep" not in extra else []
    t0 = time.perf_counter()
    r = hil("run", "paper_sec5_2", "--firmware", target, *lockstep, *extra, "--log", str(log))
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"hil run --firmware {target} exited {r.returncode}:\n{r.stdout}{r.stderr}")
    return wall, r.stdout, r.stderr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--realtime", action="store_true", help="also PIL in real time (30 s a run)")
    args = ap.parse_args()
    hil("run", "paper_sec5_2", "--firmware", "sil", "--duration", "0.1", "--allow-skip", "--no-log")  # builds
    hil("run", "paper_sec5_2", "--firmware", "pil", "--duration", "0.1", "--allow-skip", "--no-log")
    print(f"load before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min), {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        for target, extra in (("sil", ()), ("pil", ())) + ((("pil", ("--no-lockstep",)),) if args.realtime else ()):
            walls, loops, identical, cost = [], [], [], ""
            for i in range(args.repeats):
                log = Path(tmp) / f"{target}{i}.mcap"
                wall, out, _ = timed_run(target, log, *extra)
                walls.append(wall)
                steps_logged = read_log(log).plant_steps
                loops.append(steps_logged[-1]["wake"] - steps_logged[0]["wake"])  # the loop alone
                if "--no-lockstep" not in extra:
                    identical.append(hil("replay", str(log)).stdout.split(" (")[0])
                m = re.search(r"firmware pil: (\d+) instructions per control step \(min (\d+), max (\d+)", out)
                if m:
                    cost = f"; instructions per step median {m[1]} (min {m[2]}, max {m[3]})"
                steps = re.search(r"steps: (\d+) run, (\d+) on a fresh command, (\d+) safe", out)
            med = statistics.median(walls)
            mode = "real time" if "--no-lockstep" in extra else "lockstep"
            loop = statistics.median(loops)
            print(f"{target} {mode}: whole command median {med:.2f} s over {len(walls)} runs (min {min(walls):.2f}, "
                  f"max {max(walls):.2f}): {DURATION / med:.1f}x real time; the loop alone {loop:.2f} s, "
                  f"{DURATION / loop:.1f}x{cost}")  # fmt: skip
            if identical:
                print(f"    replay: {'; '.join(sorted(set(identical)))}")
            if steps and mode == "real time":
                print(f"    plant: {steps[0]}")
    print(f"load after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
