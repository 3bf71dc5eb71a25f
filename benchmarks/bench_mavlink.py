"""MAVLink transport timing. Run inside the private namespace (udp needs it):

    tests/netns.sh env PYTHONPATH=$PWD python3 benchmarks/bench_mavlink.py [--quick]

(1) codec cost per message, median of N calls each timed alone (``perf_counter_ns``):
    ``MavlinkCodec.encode`` and ``MavlinkCodec.feed`` (one datagram per packet, as the udp
    port hands them over) of a PlantState (HIL_STATE_QUATERNION), an ActuatorCommand
    (HIL_ACTUATOR_CONTROLS) and a ControllerStatus (NAMED_VALUE_FLOAT x2 + HEARTBEAT: the
    three packets together count as one message), unsigned and signed (a 32-byte key),
    next to ``hil.links.can.codec.Encoder.encode`` / ``Decoder.decode`` of the same values (one CAN
    frame each; the decoder with the Sec. 5.2 real-time receive settings, as a CAN port has
    them), as the ratio MAVLink / CAN. Every decoded message is checked to be accepted.
(2) lockstep real-time factor of the 30 s Sec. 5.2 scenario (simulated time / wall time),
    median (and best) of R runs each, the two buses interleaved: the loop alone (``run_hil``
    in process; the span between the first and the last cycle's wake time of the cycle
    records, so the plant's start-up is left out), the ``run_hil`` call, and the whole
    command (``hil run ... --lockstep --no-log`` as a subprocess, interpreter start-up
    included); over ``--bus mavlink`` (udp, with the default GCS mirror) and, in the same
    run, ``--bus udp`` (CAN over udp multicast).
(3) a real-time run at Ts = 0.01 s over MAVLink udp (``run_hil(..., lockstep=False)``):
    wake lateness, state age, compute time, overruns, SAFE cycles, skipped states; once as
    is and once with ``realtime=True`` (SCHED_FIFO, mlockall, controller on CPU 0, plant on
    CPU 1), whose refusals (no privileges) are reported as they come.
(4) the state-to-command round trip over MAVLink udp, measured at a scripted plant in this
    process (``MavlinkCodec`` + a udp socket, the plant model integrated with the commands it
    gets) against a real controller node (``hil control`` subprocess, udpin): from just before
    the ``sendto`` of state k to the receipt of the command whose ``time_usec`` names k.
    In lockstep (ping-pong: state k+1 only after the answer to k) that is transport +
    decode + one controller cycle + encode; in real time the controller runs its cycle a
    fixed phase (0.5 Ts) after the state's arrival by design, so the figure is also given
    less that phase.

Figures are medians / percentiles of one run each; goals in brackets; no asserts on timing.
A table, then one JSON line with every figure. About 2 minutes on 2 cores by default
(``--quick``: about 35 s; ``--calls``, ``--repeats``, ``--rt-duration``, ``--rtt-duration``
to run longer). The machine's cores, CPU, Python and load average (at the start and the
end) are printed: on a shared machine the neighbours' load moves every figure here.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import select
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.links.can.bus import in_private_netns, parse_bus_spec
from hil.links.can.codec import Decoder, Encoder
from hil.links.mavlink.codec import MavlinkCodec, MavlinkSettings
from hil.links.open import LinkSpec, MavlinkSpec, receive_settings
from hil.log.stats import Distribution
from hil.nodes.runner import run_hil
from hil.scenario.config import Scenario, load_scenario
from hil.sim.plant import PlantSimulator
from hil.values import KINDS, ActuatorCommand, ControllerStatus, PlantState

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
KEY = bytes(32)
RT_PORT = 14591  # the round trip's controller endpoint (udpin); the namespace is private
GOAL_LOOP, GOAL_CMD, GOAL_LATE_P99 = 20.0, 10.0, 0.2e-3

Clock = Callable[[], int]


def median_us(times_ns: list[int]) -> float:
    return statistics.median(times_ns) / 1e3


def pct_ms(d: Distribution) -> dict[str, float]:
    return {"p50": d.percentile(50) * 1e3, "p99": d.percentile(99) * 1e3, "max": d.max * 1e3}


def fmt_ms(d: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:7.3f}" for k, v in d.items()) + " ms"


# ----------------------------------------------------------------------------- (1) codec


def _values(n: int) -> dict[str, list[Any]]:
    return {
        "PlantState": [PlantState(1.0 + 1e-4 * i, -1.0) for i in range(n)],
        "ActuatorCommand": [ActuatorCommand(5.0, i & 0xF, (1000 + i) & 0xFFFF) for i in range(n)],
        "ControllerStatus": [ControllerStatus("RUN", 0.5, 0.1, 0) for _ in range(n)],
    }


def _mav_pair(sender_role: str, ts: float, key: bytes | None) -> tuple[MavlinkCodec, MavlinkCodec]:
    settings = MavlinkSettings(signing_key=key)
    receiver_role = "controller" if sender_role == "plant" else "plant"
    return MavlinkCodec(settings, sender_role, ts), MavlinkCodec(settings, receiver_role, ts)  # type: ignore[arg-type]


def mavlink_codec_cost(sc: Scenario, n: int, key: bytes | None) -> dict[str, dict[str, float]]:
    """Median encode and feed time (us) per message of each kind over MAVLink."""
    clock: Clock = time.perf_counter_ns
    out: dict[str, dict[str, float]] = {}
    expect = {
        "PlantState": "plant_state",
        "ActuatorCommand": "actuator_command",
        "ControllerStatus": "controller_status",
    }
    for name, values in _values(n).items():
        enc, dec = _mav_pair("plant" if name == "PlantState" else "controller", sc.ts, key)
        t_enc: list[int] = []
        packets: list[list[bytes]] = []
        for i, v in enumerate(values):
            t0 = clock()
            pk = enc.encode(v, i)
            t_enc.append(clock() - t0)
            packets.append([raw for _, raw in pk])
        t_dec: list[int] = []
        accepted = 0
        for pk in packets:
            t = 0
            last = None
            for raw in pk:
                t0 = clock()
                got = dec.feed(raw, datagram=True)
                t += clock() - t0
                last = got[-1]
            t_dec.append(t)
            accepted += last is not None and last.ok and last.kind == expect[name] and last.value is not None
        if accepted != n:
            raise SystemExit(
                f"MAVLink decode of {name} ({'signed' if key else 'unsigned'}): {accepted} of {n} accepted"
            )
        out[name] = {
            "encode_us": median_us(t_enc),
            "decode_us": median_us(t_dec),
            "packets": len(packets[0]),
            "bytes": sum(map(len, packets[0])),
        }
    return out


def can_codec_cost(sc: Scenario, n: int) -> dict[str, dict[str, float]]:
    """Median ``Encoder.encode`` and ``Decoder.decode`` time (us) per frame of each kind."""
    clock: Clock = time.perf_counter_ns
    rs = receive_settings(sc, False, KINDS)
    out: dict[str, dict[str, float]] = {}
    for name, values in _values(n).items():
        enc = Encoder(sc.hil.frame_ids(), sc.hil.dbc_path)
        dec = Decoder(sc.hil.frame_ids(), sc.hil.dbc_path, rs.sequence, rs.plausibility)
        t_enc: list[int] = []
        frames = []
        for v in values:
            t0 = clock()
            f = enc.encode(v)
            t_enc.append(clock() - t0)
            frames.append(f)
        t_dec: list[int] = []
        accepted = 0
        for i, f in enumerate(frames):
            t0 = clock()
            r = dec.decode(f.arbitration_id, f.data, f.extended, now=i * sc.ts)
            t_dec.append(clock() - t0)
            accepted += r.ok or (i < 2 and r.reject == "sync")  # a new sequence synchronises first
        if accepted != n:
            raise SystemExit(f"CAN decode of {name}: {accepted} of {n} accepted")
        out[name] = {"encode_us": median_us(t_enc), "decode_us": median_us(t_dec), "packets": 1, "bytes": 8}
    return out


# ----------------------------------------------------------------------------- (2) lockstep


def lockstep_loop(sc: Scenario, spec: LinkSpec) -> tuple[float, float]:
    """Real-time factor of one lockstep run: the loop (first to last wake), the run_hil call."""
    ends: dict[str, dict] = {}

    def keep_ends(r: dict) -> None:
        ends.setdefault("first", r)
        ends["last"] = r

    t0 = time.perf_counter()
    outcome, code = run_hil(sc, spec, lockstep=True, duration=None, hooks={"on_cycle": keep_ends})
    call = time.perf_counter() - t0
    if code != 0 or outcome.stats.cycles != round(sc.duration / sc.ts):
        raise SystemExit(f"lockstep run over {spec} failed: plant exit {code}, {outcome.stats.cycles} cycles")
    first, last = ends["first"], ends["last"]
    loop = (last["cycle"] - first["cycle"]) * sc.ts / (last["wake"] - first["wake"])
    return loop, sc.duration / call


def lockstep_command(sc: Scenario, bus: str) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(SEC52), "--bus", bus, "--lockstep", "--no-log"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(
            f"hil run --bus {bus} --lockstep: exit {proc.returncode}: {proc.stderr.strip()[-300:]}"
        )
    return sc.duration / wall


def lockstep(sc: Scenario, repeats: int) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for label, spec, bus in (("mavlink", MavlinkSpec(), "mavlink"), ("udp", parse_bus_spec("udp"), "udp")):
        loops, calls, cmds = [], [], []
        for _ in range(repeats):  # interleaved, so that a busy spell of the machine hits both alike
            loop, call = lockstep_loop(sc, spec)
            loops.append(loop)
            calls.append(call)
            cmds.append(lockstep_command(sc, bus))
        out[label] = {
            "loop": statistics.median(loops),
            "run_hil": statistics.median(calls),
            "command": statistics.median(cmds),
            # the best of the runs: what the machine gives when the neighbours are quiet
            "loop_best": max(loops),
            "command_best": max(cmds),
        }
    return out


# ----------------------------------------------------------------------------- (3) real time


def realtime_run(sc: Scenario, duration: float, rt: bool) -> dict[str, Any]:
    affinity = os.sched_getaffinity(0)
    policy = os.sched_getscheduler(0)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            outcome, code = run_hil(
                sc, MavlinkSpec(), lockstep=False, duration=duration, realtime=rt, cpu=0 if rt else None
            )
        granted = os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getaffinity(0)
    finally:  # the controller ran in this thread: give the rest of the benchmark its CPUs back
        os.sched_setaffinity(0, affinity)
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, os.sched_param(0))
    st = outcome.stats
    n = round(duration / sc.ts)
    warnings = [
        line.removeprefix("hil: warning: ") for line in err.getvalue().splitlines() if "warning" in line
    ]
    return {
        "realtime": rt,
        "plant_exit": code,
        "expected_cycles": n,
        "cycles": st.cycles,
        "stepped": st.stepped,
        "overruns": st.overruns,
        "safe_cycles": st.safe_cycles,
        "skipped_states": st.skipped_states,
        "lateness_ms": pct_ms(st.lateness),
        "state_age_ms": pct_ms(st.state_age),
        "compute_ms": pct_ms(st.compute),
        "warnings": warnings,
        "sched_fifo": granted[0],
        "cpus": sorted(granted[1]),
    }


# ----------------------------------------------------------------------------- (4) round trip


class ScriptedPlant:
    """The vehicle side of a MAVLink udp link, in this process: states out, commands timed in."""

    def __init__(self, sc: Scenario, port: int, lockstep: bool):
        self.sc = sc
        self.codec = MavlinkCodec(MavlinkSettings(), "plant", sc.ts, lockstep=lockstep)
        self.plant = PlantSimulator(sc.model, sc.fault, sc.x0, sc.ts, sc.substeps)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer = ("127.0.0.1", port)
        self.sent: dict[int, float] = {}
        self.answered: dict[int, float] = {}  # state k -> receipt of the first command naming k
        self.u = 0.0

    def send_state(self) -> int:
        k = self.plant.k
        packets = self.codec.encode(PlantState(self.plant.x1, self.plant.x2), k)
        t = time.perf_counter()
        for _, raw in packets:
            with contextlib.suppress(ConnectionRefusedError):  # the controller not up yet
                self.sock.sendto(raw, self.peer)
        self.sent.setdefault(k, t)
        return k

    def receive(self, timeout: float) -> None:
        """Take what comes within ``timeout`` s (returns at the first datagram batch)."""
        if not select.select([self.sock], [], [], max(0.0, timeout))[0]:
            return
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            t = time.perf_counter()
            for d in self.codec.feed(data, datagram=True):
                if d.ok and d.kind == "actuator_command" and d.index is not None:
                    if d.index not in self.answered:
                        self.answered[d.index] = t
                    self.u = d.value.u  # type: ignore[union-attr]

    def close(self) -> None:
        self.sock.close()

    def round_trips(self, skip: int) -> list[float]:
        return [
            self.answered[k] - self.sent[k] for k in sorted(self.answered) if k >= skip and k in self.sent
        ]


def controller_process(duration: float, lockstep: bool) -> subprocess.Popen:
    args = [sys.executable, "-m", "hil", "control", str(SEC52), "--bus", f"mavlink:udpin:127.0.0.1:{RT_PORT}",
            "--duration", f"{duration:g}", "--no-log", "--allow-skip"]  # fmt: skip
    return subprocess.Popen(
        args + (["--lockstep"] if lockstep else []),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def round_trip_lockstep(sc: Scenario, steps: int) -> dict[str, Any]:
    """Ping-pong: state k, wait for the command answering k, integrate, state k+1."""
    ctrl = controller_process(steps * sc.ts, lockstep=True)
    plant = ScriptedPlant(sc, RT_PORT, lockstep=True)
    try:
        end = time.monotonic() + 30.0  # start-up: re-send state 0 until the controller answers
        while 0 not in plant.answered and time.monotonic() < end:
            plant.send_state()
            plant.receive(0.1)
        while plant.plant.k < steps - 1 and ctrl.poll() is None:
            k = plant.plant.k
            give_up = time.monotonic() + 2.0
            while k not in plant.answered and time.monotonic() < give_up:
                plant.receive(give_up - time.monotonic())
            if k not in plant.answered:
                raise SystemExit(f"lockstep round trip: no command answering state {k}")
            plant.plant.advance(plant.u)
            plant.send_state()
        ctrl.wait(timeout=30)
    finally:
        ctrl.kill()
        plant.close()
    rtt = plant.round_trips(skip=10)  # state 0 was re-sent while the controller started
    return {"n": len(rtt), **pct_ms(Distribution.of(rtt))}


def round_trip_realtime(sc: Scenario, duration: float) -> dict[str, Any]:
    """States every Ts on this process's clock; commands taken as they come (zero-order hold)."""
    ctrl = controller_process(duration, lockstep=False)
    plant = ScriptedPlant(sc, RT_PORT, lockstep=False)
    ts = sc.ts
    try:
        # Wait for the controller: state 0 every 0.1 s until it answers, then the plant's clock starts.
        end = time.monotonic() + 30.0
        while 0 not in plant.answered and time.monotonic() < end:
            plant.send_state()
            plant.receive(0.1)
        start = time.perf_counter()
        k = 0
        while ctrl.poll() is None and k < round(duration / ts) + 200:
            k += 1
            tick = start + k * ts
            while (now := time.perf_counter()) < tick:
                plant.receive(tick - now)
            plant.plant.advance(plant.u)
            plant.send_state()
        ctrl.wait(timeout=30)
    finally:
        ctrl.kill()
        plant.close()
    rtt = plant.round_trips(skip=round(1.0 / ts))  # the first second: the phase tracker settles
    d = Distribution.of(rtt)
    less = Distribution.of([r - 0.5 * ts for r in rtt])
    last = max(plant.answered, default=-1)  # later states went out after the controller's last cycle
    missing = sum(1 for k in plant.sent if round(1.0 / ts) <= k <= last and k not in plant.answered)
    return {"n": len(rtt), **pct_ms(d), "less_phase": pct_ms(less), "unanswered": missing}


# ----------------------------------------------------------------------------- report


def machine() -> dict[str, Any]:
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {
        "cores": os.cpu_count(),
        "cpu": model,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_avg": [round(x, 2) for x in os.getloadavg()],
    }


def rounded(x: Any) -> Any:
    """``x`` with every float to 4 significant digits (the JSON line)."""
    if isinstance(x, float):
        return float(f"{x:.4g}")
    if isinstance(x, dict):
        return {k: rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [rounded(v) for v in x]
    return x


def goal(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer calls and runs, shorter real-time runs")
    ap.add_argument("--calls", type=int, default=20_000, help="codec calls per median (default 20000)")
    ap.add_argument("--repeats", type=int, default=3, help="lockstep runs per figure (default 3)")
    ap.add_argument("--rt-duration", type=float, default=20.0, help="s of each real-time run (default 20)")
    ap.add_argument(
        "--rtt-duration", type=float, default=10.0, help="s of the real-time round trip (default 10)"
    )
    ap.add_argument("--no-realtime-priority", action="store_true", help="skip the realtime=True run")
    args = ap.parse_args()
    if args.quick:
        args.calls, args.repeats, args.rt_duration, args.rtt_duration = 3000, 1, 5.0, 4.0
    if not in_private_netns():
        print(
            "run me under tests/netns.sh (udp multicast and fixed ports need the private namespace)",
            file=sys.stderr,
        )
        return 2
    t_start = time.perf_counter()
    m = machine()
    print(
        f"machine: {m['cores']} cores ({m['cpu'] or 'unknown CPU'}), Python {m['python']}, {m['platform']}, "
        f"load average {m['load_avg'][0]:.2f} at start"
    )
    print("note: a shared machine; figures are of one run and move with the neighbours' load\n")
    sc = load_scenario(SEC52)
    result: dict[str, Any] = {"machine": m}

    # (1)
    can = can_codec_cost(sc, args.calls)
    mav = {
        "unsigned": mavlink_codec_cost(sc, args.calls, None),
        "signed": mavlink_codec_cost(sc, args.calls, KEY),
    }
    result["codec_us"] = {"can": can, **mav}
    print(f"(1) codec cost per message, median of {args.calls} calls each [us]; ratio = MAVLink / CAN")
    print(
        "| message | CAN enc | CAN dec | MAVLink enc | dec | ratio enc / dec | signed enc | dec | ratio enc / dec |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name in can:
        c, u, s = can[name], mav["unsigned"][name], mav["signed"][name]
        print(
            f"| {name} ({u['packets']} pkt, {u['bytes']} / {s['bytes']} B) | {c['encode_us']:.1f} | {c['decode_us']:.1f} | "
            f"{u['encode_us']:.1f} | {u['decode_us']:.1f} | "
            f"{u['encode_us'] / c['encode_us']:.2f} / {u['decode_us'] / c['decode_us']:.2f} | "
            f"{s['encode_us']:.1f} | {s['decode_us']:.1f} | "
            f"{s['encode_us'] / c['encode_us']:.2f} / {s['decode_us'] / c['decode_us']:.2f} |"
        )
    print()

    # (2)
    ls = lockstep(sc, args.repeats)
    result["lockstep_rtf"] = ls
    print(
        f"(2) lockstep {sc.duration:g} s Sec. 5.2, real-time factor (simulated / wall), median of {args.repeats}"
    )
    print("| bus | loop alone (best) | run_hil call | whole `hil run --lockstep --no-log` (best) |")
    print("|---|---|---|---|")
    for bus, r in ls.items():
        print(
            f"| {bus} | {r['loop']:.1f}x ({r['loop_best']:.1f}x) | {r['run_hil']:.1f}x | "
            f"{r['command']:.1f}x ({r['command_best']:.1f}x) |"
        )
    ml = ls["mavlink"]
    print(
        f"goals over MAVLink: loop >= {GOAL_LOOP:g}x {goal(ml['loop'] >= GOAL_LOOP)}, "
        f"whole command >= {GOAL_CMD:g}x {goal(ml['command'] >= GOAL_CMD)}; "
        f"MAVLink / CAN-over-udp: loop {ml['loop'] / ls['udp']['loop']:.2f}, "
        f"command {ml['command'] / ls['udp']['command']:.2f}\n"
    )

    # (3)
    runs = [realtime_run(sc, args.rt_duration, False)]
    if not args.no_realtime_priority:
        runs.append(realtime_run(sc, args.rt_duration, True))
    result["realtime"] = runs
    print(f"(3) real time, Ts = {sc.ts * 1e3:g} ms, {args.rt_duration:g} s over MAVLink udp")
    for r in runs:
        mode = "realtime=True (SCHED_FIFO, mlockall, CPU 0 / 1)" if r["realtime"] else "SCHED_OTHER"
        print(f"  -- {mode}")
        if r["realtime"]:
            print(
                f"     granted: SCHED_FIFO {'yes' if r['sched_fifo'] else 'no'}, controller on CPUs {r['cpus']}"
            )
        for w in r["warnings"]:
            print(f"     refused: {w}")
        print(f"     wake lateness : {fmt_ms(r['lateness_ms'])}   [p99 <= {GOAL_LATE_P99 * 1e3:g} ms: "
              f"{goal(r['lateness_ms']['p99'] <= GOAL_LATE_P99 * 1e3)}]")  # fmt: skip
        print(f"     state age     : {fmt_ms(r['state_age_ms'])}")
        print(f"     compute time  : {fmt_ms(r['compute_ms'])}")
        print(
            f"     cycles {r['cycles']} of {r['expected_cycles']}, fresh {r['stepped']}, overruns {r['overruns']}, "
            f"SAFE {r['safe_cycles']}, skipped states {r['skipped_states']}, plant exit {r['plant_exit']}"
        )
    print()

    # (4)
    steps = round(sc.duration / sc.ts) if not args.quick else 1000
    rtl = round_trip_lockstep(sc, steps)
    rtr = round_trip_realtime(sc, args.rtt_duration)
    result["round_trip_ms"] = {"lockstep": rtl, "realtime": rtr}
    print(
        "(4) state -> command round trip over MAVLink udp, at a scripted plant, `hil control` as the controller"
    )
    print(
        f"     lockstep ping-pong ({rtl['n']} states): p50 {rtl['p50']:.3f}  p99 {rtl['p99']:.3f}  max {rtl['max']:.3f} ms"
    )
    print(
        f"     real time, {args.rtt_duration:g} s ({rtr['n']} states, {rtr['unanswered']} unanswered): "
        f"p50 {rtr['p50']:.3f}  p99 {rtr['p99']:.3f}  max {rtr['max']:.3f} ms; less the 0.5 Ts phase: "
        f"p50 {rtr['less_phase']['p50']:.3f}  p99 {rtr['less_phase']['p99']:.3f} ms"
    )
    result["goals"] = {
        "lockstep_loop_20x": ml["loop"] >= GOAL_LOOP,
        "lockstep_command_10x": ml["command"] >= GOAL_CMD,
        **{
            f"realtime{'_priority' if r['realtime'] else ''}_lateness_p99_0.2ms": r["lateness_ms"]["p99"]
            <= GOAL_LATE_P99 * 1e3
            for r in runs
        },
    }
    result["seconds"] = round(time.perf_counter() - t_start, 1)
    result["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"\n({result['seconds']:.0f} s; load average {result['load_avg_end'][0]:.2f} at the end)")
    print(json.dumps(rounded(result), separators=(",", ":")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
