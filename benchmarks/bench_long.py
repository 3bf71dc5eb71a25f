"""Memory of a long run: RSS of ``hil control`` (and of ``hil plant``) over a real-time run.

    tests/netns.sh python3 benchmarks/bench_long.py [--minutes 10] [--split 1m]

Starts the controller alone, without --duration (it runs until stopped, as for days),
logging with ``--log-split``, and a plant emulator process over udp; samples both
processes' RSS every few seconds; after ``--minutes`` stops the controller with SIGINT
(safe command, summary) and replays the log set. Prints the RSS growth between minute 1
and the end (goal: < 5 MB for 10 minutes), the number of log files, and the run's summary
figures.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.links.can.bus import in_private_netns

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
SAMPLE_S = 5.0


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` in MB (``VmRSS`` of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def hil(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "hil", *args], env=env, cwd=ROOT, **kw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the run (default 10)")
    ap.add_argument("--split", default="1m", help="--log-split of the controller's log (default 1m)")
    args = ap.parse_args()
    if not in_private_netns():
        raise SystemExit("run me under tests/netns.sh (udp multicast needs the private namespace)")
    seconds = args.minutes * 60.0
    baseline_at = min(60.0, seconds / 2)  # minute 1, or half-way through a shorter run
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "long.mcap"
        out = Path(d) / "control.txt"
        with open(out, "w") as fh:
            control = hil("control", str(SEC52), "--bus", "udp", "--log", str(base), "--log-split", args.split,
                          stdout=fh, stderr=subprocess.STDOUT)  # fmt: skip
        plant = hil("plant", str(SEC52), "--bus", "udp", "--duration", repr(seconds + 30.0),
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        samples: list[tuple[float, float, float]] = []  # (s since start, control MB, plant MB)
        start = time.monotonic()
        try:
            while (now := time.monotonic() - start) < seconds:
                if control.poll() is not None or plant.poll() is not None:
                    raise SystemExit(f"a node ended early: control {control.poll()}, plant {plant.poll()}")
                samples.append((now, rss_mb(control.pid), rss_mb(plant.pid)))
                time.sleep(min(SAMPLE_S, max(0.0, seconds - now)))
            samples.append((time.monotonic() - start, rss_mb(control.pid), rss_mb(plant.pid)))
        finally:
            control.send_signal(signal.SIGINT)
            code = control.wait(60)
            plant.terminate()
            plant.wait(30)
        files = sorted(Path(d).glob("long-*.mcap"))
        size = sum(f.stat().st_size for f in files)
        replayed = hil("replay", str(base), stdout=subprocess.PIPE, text=True)
        replay_line = replayed.communicate()[0].strip().splitlines()
        summary = out.read_text().splitlines()
    at_base = min(samples, key=lambda s: abs(s[0] - baseline_at))
    end = samples[-1]
    peak = max(s[1] for s in samples)
    print(f"hil control (real time, udp, --log-split {args.split}) for {end[0] / 60:.1f} min, exit {code}")
    print(
        f"control RSS: {at_base[1]:.1f} MB at {at_base[0]:.0f} s, {end[1]:.1f} MB at {end[0]:.0f} s: "
        f"growth {end[1] - at_base[1]:+.2f} MB (peak {peak:.1f} MB)   [< 5 MB from minute 1 to 10]"
    )
    print(
        f"plant RSS:   {at_base[2]:.1f} MB at {at_base[0]:.0f} s, {end[2]:.1f} MB: growth {end[2] - at_base[2]:+.2f} MB"
    )
    print(f"log: {len(files)} files, {size / 1e6:.1f} MB; replay: {replay_line[0] if replay_line else '?'}")
    for line in summary:
        if line.startswith(("cycles:", "wake lateness", "compute time", "state age")):
            print(f"  {line}")


if __name__ == "__main__":
    main()
