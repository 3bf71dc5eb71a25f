"""Memory of a long run: RSS of ``hil control`` and of ``hil plant`` over a real-time run.

    tests/netns.sh python3 benchmarks/bench_long.py [--minutes 10] [--mode split] [--mode log] [--split 1m]

The README's long-run setup: the controller alone, without --duration (it runs until
stopped, as for days), against a plant emulator process over udp, in real time. Each
``--mode`` is one such run, one after the other: ``split`` logs with ``--log-split``
(default 1m), ``log`` to one file, ``none`` with ``--no-log``. Both processes' RSS
(``VmRSS`` of /proc/PID/status) is sampled every ``--every`` s (default 5; ``--samples
FILE.csv`` keeps them). After
``--minutes`` the controller is stopped with SIGINT (safe command, summary) and the log
(set) is replayed.

Printed per mode, all measured in that run: RSS at minute 1 and at the end (each the
median of the samples within 15 s of that time, so one sample's noise does not decide),
the growth between them, the growth per minute (the Theil-Sen slope from minute 1 on: the
median of the slopes between every two samples), the peak; the log's files, size and
chunks (and the chunk index an unsplit file keeps in memory until it is finished); the
replay's verdict and the run's timing lines; the load average before and after. The goal
(issue 16): < 1 MB from minute 1 to minute 10, < 2 MB over 60 minutes.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.links.can.bus import in_private_netns

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
MODES = ("split", "log", "none")
NEAR_S = 15.0  # samples within this of minute 1 / the end make its figure


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` in MB (``VmRSS`` of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def hil(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "hil", *args], env=env, cwd=ROOT, **kw)


def near(samples: list[tuple[float, float]], at: float) -> float:
    """Median of the values sampled within NEAR_S of ``at`` (the nearest one if none is)."""
    close = [v for t, v in samples if abs(t - at) <= NEAR_S]
    return statistics.median(close) if close else min(samples, key=lambda s: abs(s[0] - at))[1]


def slope_per_minute(samples: list[tuple[float, float]]) -> float:
    """Theil-Sen: the median of the slopes (MB/min) between every two samples."""
    slopes = [
        (v2 - v1) / ((t2 - t1) / 60.0)
        for i, (t1, v1) in enumerate(samples)
        for t2, v2 in samples[i + 1 :]
        if t2 - t1 >= 1.0
    ]
    return statistics.median(slopes) if slopes else float("nan")


def chunks_of(files: list[Path]) -> tuple[int, int]:
    """Chunks in the log files, and the most in one file (what one writer indexes)."""
    from mcap.reader import make_reader

    counts = []
    for f in files:
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
        counts.append(len(summary.chunk_indexes) if summary is not None else 0)
    return sum(counts), max(counts, default=0)


def run(mode: str, minutes: float, split: str, every: float, samples_csv: Path | None = None) -> None:
    seconds = minutes * 60.0
    baseline_at = min(60.0, seconds / 2)  # minute 1, or half-way through a shorter run
    load_before = loadavg()
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "long.mcap"
        out = Path(d) / "control.txt"
        log_args = {"split": ["--log", str(base), "--log-split", split], "log": ["--log", str(base)],
                    "none": ["--no-log"]}[mode]  # fmt: skip
        with open(out, "w") as fh:
            control = hil(
                "control", str(SEC52), "--bus", "udp", *log_args, stdout=fh, stderr=subprocess.STDOUT
            )
        plant = hil("plant", str(SEC52), "--bus", "udp", "--duration", repr(seconds + 60.0),
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        ctl: list[tuple[float, float]] = []  # (s since start, MB)
        plt: list[tuple[float, float]] = []
        start = time.monotonic()
        try:
            while True:
                now = time.monotonic() - start
                if control.poll() is not None or plant.poll() is not None:
                    raise SystemExit(f"a node ended early: control {control.poll()}, plant {plant.poll()}")
                ctl.append((now, rss_mb(control.pid)))
                plt.append((now, rss_mb(plant.pid)))
                if now >= seconds:
                    break
                time.sleep(min(every, max(0.0, seconds - now)))
        finally:
            control.send_signal(signal.SIGINT)
            code = control.wait(60)
            plant.terminate()
            plant.wait(30)
        load_after = loadavg()
        files = sorted(Path(d).glob("long*.mcap"))
        size = sum(f.stat().st_size for f in files)
        chunks, most = chunks_of(files) if files else (0, 0)
        replay_line = []
        if files:
            replayed = hil("replay", str(base), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            replay_line = replayed.communicate()[0].strip().splitlines()
        summary = out.read_text().splitlines()
    if samples_csv is not None:
        name = f"{samples_csv.stem}-{mode}{samples_csv.suffix or '.csv'}"
        with open(samples_csv.with_name(name), "w") as fh:
            fh.write("s,control_mb,plant_mb\n")
            fh.writelines(f"{t:.1f},{c:.3f},{p:.3f}\n" for (t, c), (_, p) in zip(ctl, plt, strict=True))
    end = ctl[-1][0]
    label = {"split": f"--log-split {split}", "log": "one --log file", "none": "--no-log"}[mode]
    print(f"== hil control (real time, udp, {label}) for {end / 60:.1f} min, exit {code}; "
          f"load {load_before} -> {load_after}")  # fmt: skip
    for who, samples in (("control", ctl), ("plant", plt)):
        late = [s for s in samples if s[0] >= baseline_at]
        a, b = near(samples, baseline_at), near(samples, end)
        print(
            f"{who:8s} RSS: {a:.2f} MB at {baseline_at:.0f} s, {b:.2f} MB at {end:.0f} s: growth {b - a:+.2f} MB, "
            f"{slope_per_minute(late):+.3f} MB/min (Theil-Sen, {len(late)} samples), "
            f"peak {max(v for _, v in samples):.2f} MB   [goal: < 1 MB minute 1 -> 10, < 2 MB in 60 min]"
        )
    if files:
        print(f"log: {len(files)} files, {size / 1e6:.1f} MB, {chunks} chunks ({chunks / (end / 60):.0f} per minute, "
              f"at most {most} in one file); replay: {replay_line[-1] if replay_line else '?'}")  # fmt: skip
    for line in summary:
        if line.startswith(("cycles:", "wake lateness", "compute time", "state age")):
            print(f"  {line}")
    sys.stdout.flush()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of each run (default 10)")
    ap.add_argument("--mode", action="append", choices=MODES, help="split (default), log, none; repeatable")
    ap.add_argument("--split", default="1m", help="--log-split of mode split (default 1m)")
    ap.add_argument("--every", type=float, default=5.0, help="s between RSS samples (default 5)")
    ap.add_argument("--samples", type=Path, help="also write every sample to SAMPLES-<mode>.csv")
    args = ap.parse_args()
    if not in_private_netns():
        raise SystemExit("run me under tests/netns.sh (udp multicast needs the private namespace)")
    for mode in dict.fromkeys(args.mode or ["split"]):
        run(mode, args.minutes, args.split, args.every, args.samples)


if __name__ == "__main__":
    main()
