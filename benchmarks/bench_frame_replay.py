"""Frame replay speed (``hil replay LOG``, the default whole-chain replay) of a lockstep log
(by default a fresh 30 s Sec. 5.2 run), as a real-time factor (the log's run time / replay
wall time), next to the cycle-record replay (``--fast``). The run time and the cycle count
are read from the log itself.

    python3 benchmarks/bench_frame_replay.py [--repeats 5] [--log FILE]

The goal is >= 150x (issue 20; it was >= 100x). The replay runs the node's own code per
cycle: two frames decoded (the compiled layout, CRC, E2E), the supervisor, one firmware
step, two frames encoded and compared; "replay" is that alone, "with reading" adds reading
the frames and cycles from the MCAP file (JSON), as ``hil replay`` does. "cantools codec" is
the same replay with ``Encoder``/``Decoder(compiled=False)``, the A/B of the compiled
layout. Median and best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from hil.cli import main
from hil.diagnose.framereplay import FrameReplay, scenario_for_frames
from hil.diagnose.replay import replay, scenario_from_log
from hil.log.reader import read_log
from hil.log.recorder import TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_MAVLINK, TOPIC_SUMMARY

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
TOPICS = {TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_MAVLINK, TOPIC_SUMMARY}


def make_log(path: Path) -> None:
    code = main(["run", str(SEC52), "--bus", "virtual:bench-frame-replay", "--lockstep", "--log", str(path)])
    if code != 0:
        raise SystemExit(f"the lockstep run failed with exit code {code}")


def log_span(path: Path) -> tuple[int, float]:
    """(cycles, s of run) of the log: its cycle records and its scenario's Ts."""
    contents = read_log(path, {TOPIC_CYCLE, TOPIC_SUMMARY})
    sc = scenario_from_log(contents.attachments, path)
    return len(contents.cycles), len(contents.cycles) * sc.ts


def time_frames(path: Path) -> tuple[float, float, str]:
    """(replay s, read + replay s, result line)."""
    t0 = time.perf_counter()
    contents = read_log(path, TOPICS)
    t1 = time.perf_counter()
    sc, tmp = scenario_for_frames(contents.attachments, path)
    r = FrameReplay(sc, lockstep=contents.metadata.get("lockstep") == "True")
    t2 = time.perf_counter()
    result = r.run(contents.cycles, contents.frames, contents.complete)
    t3 = time.perf_counter()
    if tmp is not None:
        tmp.cleanup()
    if not result.ok:
        raise SystemExit(f"frame replay differs: {result.describe()}")
    return t3 - t2, (t1 - t0) + (t3 - t2), result.describe()


def cantools_codec(on: bool) -> None:
    """Make every Encoder and Decoder pack through cantools (on) or the compiled layout (off)."""
    from hil.links.can.codec import Decoder, Encoder

    for cls in (Encoder, Decoder):
        defaults = list(cls.__init__.__defaults__)
        defaults[-1] = not on
        cls.__init__.__defaults__ = tuple(defaults)


def time_cycles(path: Path) -> float:
    contents = read_log(path, {TOPIC_CYCLE, TOPIC_SUMMARY})
    sc = scenario_from_log(contents.attachments, path)
    t0 = time.perf_counter()
    result = replay(sc, contents.cycles)
    dt = time.perf_counter() - t0
    assert result.ok
    return dt


def main_bench() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--log", type=Path, help="an existing lockstep log (else a 30 s Sec. 5.2 run is made)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log or Path(tmp) / "sec52-lockstep.mcap"
        if args.log is None:
            make_log(path)
        runs = [time_frames(path) for _ in range(args.repeats)]
        cantools_codec(True)
        slow = statistics.median(time_frames(path)[0] for _ in range(args.repeats))
        cantools_codec(False)
        fast = statistics.median(time_cycles(path) for _ in range(args.repeats))
        cycles, duration = log_span(path)
    replay_s = statistics.median(r[0] for r in runs)
    total_s = statistics.median(r[1] for r in runs)
    best = min(r[0] for r in runs)
    print(f"log: {args.log or 'a fresh 30 s Sec. 5.2 lockstep run'}: {cycles} cycles, {duration:g} s; {runs[0][2]}")
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; median of {args.repeats}")
    print(f"frame replay:              {replay_s * 1e3:7.1f} ms = {duration / replay_s:6.0f}x real time "
          f"({replay_s / cycles * 1e6:.0f} us per cycle; best {duration / best:.0f}x)")  # fmt: skip
    print(f"frame replay with reading: {total_s * 1e3:7.1f} ms = {duration / total_s:6.0f}x real time")
    print(f"frame replay, cantools codec: {slow * 1e3:4.1f} ms = {duration / slow:6.0f}x real time (the A/B)")
    print(
        f"cycle-record replay:       {fast * 1e3:7.1f} ms = {duration / fast:6.0f}x real time (firmware only)"
    )
    goal = "met" if duration / replay_s >= 150 else "NOT met"
    print(f"goal >= 150x (replay alone): {goal}; load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main_bench()
