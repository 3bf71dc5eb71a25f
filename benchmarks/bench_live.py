"""What ``--live`` costs the loop: real-time Sec. 5.2 runs over udp, Ts = 0.01, 10 s each:

    tests/netns.sh python3 benchmarks/bench_live.py [--seconds 10] [--repeat 5] [--realtime]

Configurations: no ``--live`` at all; ``--live`` with 0 clients; 1 client; 2 clients (one
stalled: subscribes, never reads). Clients are ``tests/live/client.mjs`` (``@foxglove/ws-protocol``
in Node; ``npm ci --prefix tests/live``). Printed per run, from the run's own log: wake
lateness p99 and compute time p99 (ms), overruns, SAFE cycles; the messages per second the
normal client received; the run process's CPU time per cycle (user + system, wait4), and
the server's share of it (minus the run without ``--live``). Goal: loop figures within 10 %
of no clients, 0 overruns. ``cat /proc/loadavg`` is printed before and after: the figures
mean little on a loaded machine. ``--realtime`` runs the loop as a HIL rig would (SCHED_FIFO:
the Node clients, the server's threads and the plant then cannot take its core); with
``--cpu N`` too, the loop is pinned to CPU N, the plant to N+1 and the server's threads keep off N. With ``--repeat N`` (default 5; one run per row says little
on a shared machine) the medians per configuration follow, with the ratios of the goal,
and the p99 over every cycle of all repeats per configuration (steadier than a median of
per-run p99s, each of which is one run's 10th-worst cycle).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.links.can.bus import in_private_netns
from hil.log.reader import read_log

ROOT = Path(__file__).resolve().parent.parent
CLIENT = ROOT / "tests" / "live" / "client.mjs"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one(seconds: float, clients: int | None, tmp: Path, realtime: bool = False, cpu: int | None = None) -> dict:
    port = free_port()
    log = tmp / f"run-{clients}.mcap"
    cmd = [sys.executable, "-m", "hil", "run", "paper_sec5_2", "--bus", "udp", "--duration", str(seconds),
           "--log", str(log), "--allow-skip"]  # fmt: skip
    if clients is not None:
        cmd += ["--live", f"127.0.0.1:{port}"]
    if realtime:
        cmd.append("--realtime")
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peers = []
    for i in range(clients or 0):
        out = tmp / f"client-{clients}-{i}.json"
        extra = ["--stall"] if i == 1 else []
        peers.append((out, subprocess.Popen(
            ["node", str(CLIENT), "--url", f"ws://127.0.0.1:{port}", "--out", str(out), "--timeout",
             str(seconds + 60), *extra], stdout=subprocess.DEVNULL,
        )))  # fmt: skip
    _, status, usage = os.wait4(run.pid, 0)
    run.returncode = os.waitstatus_to_exitcode(status)
    for _, p in peers:
        if "--stall" in p.args:
            p.terminate()
        p.wait(30)
    logged = read_log(log)
    timing = logged.summary["timing"]
    received = json.loads(peers[0][0].read_text())["counts"] if peers else {}
    return {
        "clients": "no --live" if clients is None else clients,
        "lateness_p99_ms": timing["lateness_s"]["p99"] * 1e3,
        "compute_p99_ms": timing["compute_s"]["p99"] * 1e3,
        "overruns": timing["overruns"],
        "safe": timing["safe_cycles"],
        "cycles": timing["cycles"],
        "msgs_per_s": sum(received.values()) / seconds if received else 0.0,
        "cpu_per_cycle_us": (usage.ru_utime + usage.ru_stime) / max(timing["cycles"], 1) * 1e6,
        # every cycle's own figures, for the percentiles over all repeats (``pooled``)
        "lateness_s": [c["lateness"] for c in logged.cycles],
        "compute_s": [c["compute"] for c in logged.cycles],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--realtime", action="store_true", help="the runs with --realtime (SCHED_FIFO where permitted)")
    ap.add_argument("--cpu", type=int, metavar="N",
                    help="with --realtime: the loop on CPU N, the plant on N+1, the server's threads off N")
    args = ap.parse_args()
    if not in_private_netns():
        print("run under tests/netns.sh (udp multicast in a private namespace)", file=sys.stderr)
        return 2
    print("loadavg before:", Path("/proc/loadavg").read_text().strip())
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(args.repeat):
            for clients in (None, 0, 1, 2):
                rows.append(one(args.seconds, clients, Path(d), args.realtime, args.cpu))
                time.sleep(0.5)
    base = next(r["cpu_per_cycle_us"] for r in rows if r["clients"] == "no --live")
    print(f"{'clients':>10} {'late p99':>9} {'comp p99':>9} {'overruns':>8} {'SAFE':>5} {'cycles':>6} "
          f"{'msgs/s':>7} {'CPU/cycle':>10} {'server':>8}")  # fmt: skip
    for r in rows:
        print(f"{r['clients']!s:>10} {r['lateness_p99_ms']:>7.3f}ms {r['compute_p99_ms']:>7.3f}ms "
              f"{r['overruns']:>8} {r['safe']:>5} {r['cycles']:>6} {r['msgs_per_s']:>7.0f} "
              f"{r['cpu_per_cycle_us']:>8.0f}us {r['cpu_per_cycle_us'] - base:>+6.0f}us")  # fmt: skip
    print("loadavg after: ", Path("/proc/loadavg").read_text().strip())
    if args.repeat > 1:
        medians(rows)
        pooled(rows)
    return 0


def medians(rows: list[dict]) -> None:
    """Per configuration, the median over the repeats; the server's CPU against the median
    run without ``--live``; and the goal (loop figures within 10 % of no clients, 0 overruns)."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(str(r["clients"]), []).append(r)

    def med(config: str, key: str) -> float:
        return statistics.median(r[key] for r in by[config])

    print(f"medians of {len(by['no --live'])} runs each:")
    base_cpu = med("no --live", "cpu_per_cycle_us")
    for config in by:
        print(f"{config:>10} {med(config, 'lateness_p99_ms'):>7.3f}ms {med(config, 'compute_p99_ms'):>7.3f}ms "
              f"overruns {sum(r['overruns'] for r in by[config])} in all, "
              f"CPU/cycle {med(config, 'cpu_per_cycle_us'):.0f}us ({med(config, 'cpu_per_cycle_us') - base_cpu:+.0f}us)")  # fmt: skip
    late0, comp0 = med("0", "lateness_p99_ms"), med("0", "compute_p99_ms")
    for config in ("1", "2"):
        late, comp = med(config, "lateness_p99_ms"), med(config, "compute_p99_ms")
        print(f"{config} client(s) against 0: lateness p99 x{late / late0 if late0 else float('nan'):.2f}, "
              f"compute p99 x{comp / comp0:.2f}; against no --live: lateness p99 "
              f"{late - med('no --live', 'lateness_p99_ms'):+.3f} ms, compute p99 "
              f"{comp - med('no --live', 'compute_p99_ms'):+.3f} ms")  # fmt: skip



def p99(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def pooled(rows: list[dict]) -> None:
    """The p99 over every cycle of all repeats of a configuration (repeat x 1000 cycles): one
    run's p99 is its 10th-worst wake-up, so a single late wake moves it by the whole gap to
    the next; pooled, the figure is steadier. Beside it, the spread of the per-run p99 of the
    same configuration: what separates runs that differ in nothing."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(str(r["clients"]), []).append(r)
    figures = {}
    print(f"p99 over all cycles of the {len(by['no --live'])} runs of each configuration "
          "(per-run p99 min-max beside):")  # fmt: skip
    for config, runs in by.items():
        late = p99([x for r in runs for x in r["lateness_s"]]) * 1e3
        comp = p99([x for r in runs for x in r["compute_s"]]) * 1e3
        figures[config] = late, comp
        lr = [r["lateness_p99_ms"] for r in runs]
        cr = [r["compute_p99_ms"] for r in runs]
        print(f"{config:>10} lateness {late:.3f} ms ({min(lr):.3f}-{max(lr):.3f}), "
              f"compute {comp:.3f} ms ({min(cr):.3f}-{max(cr):.3f})")  # fmt: skip
    late0, comp0 = figures["0"]
    for config in ("1", "2"):
        late, comp = figures[config]
        print(f"{config} client(s) against 0, pooled: lateness p99 x{late / late0 if late0 else float('nan'):.2f} "
              f"({(late - late0) * 1e3:+.0f} us), compute p99 x{comp / comp0:.2f} ({(comp - comp0) * 1e3:+.0f} us)")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
