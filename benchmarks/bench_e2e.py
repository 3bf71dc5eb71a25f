"""Probability that a random frame is accepted, per E2E profile, frame kind and receiver:

    python benchmarks/bench_e2e.py [--quick]

The receiver is a ``Decoder`` set up as ``hil.links.open.receive_settings(scenario, lockstep,
KINDS)`` builds it from the default ``[hil]`` settings (Sec. 5.2 scenario), in real time
and in lockstep. It follows a live genuine stream of each kind (it has accepted a frame of
typical value); a purely random 8-byte frame then arrives on that kind's id while the
genuine sender is live (at the instant of its last frame, so a foreign sequence cannot be
adopted: ``hil.links.checks.e2e``).

(a) computed: CRC x counter window x value checks, each from the DBC and the settings;
(b) measured, stage by stage: the CRC pass rate of 10^7 random frames per kind (a numpy
    CRC, checked against the codec's on 10^4 of them), then the pass rate of the later
    stages on 10^6 random frames given a valid CRC, fed to ``Decoder.decode``, and the
    product of the two; and end to end, the accepted count of those 10^7 random frames
    (the ones that pass the CRC go through ``Decoder.decode``, and all of the first 10^5,
    to see that it refuses the rest as ``bad_crc``);
(c) ``Decoder.decode`` time per frame (median) for a genuine and a random frame.

No asserts; a goal (at most 1 random frame in 10^6 accepted, default profile) is checked
against the 95 % upper bound of the measured product. About 3 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hil.links.can.codec import PROFILES, Decoder, Encoder, frame_layout
from hil.links.can.layout import CrcField, FrameLayout, ValueSignal
from hil.links.checks.e2e import COUNTER_MODULO
from hil.links.checks.plausibility import PlausibilitySettings
from hil.links.open import receive_settings
from hil.scenario.config import Scenario, load_scenario
from hil.values import KINDS, ActuatorCommand, ControllerStatus, FaultTruth, PlantState

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
MODES = {"real time": False, "lockstep": True}
GOAL = 1e-6
LEGEND = """computed = CRC x window x values, from the DBC and the [hil] defaults:
  CRC     2^-w, w the width of the DBC's CRC signal: a random frame carries the right CRC by chance
  window  max_delta / 16: of the 16 counter values only deltas 1..max_delta from the live reference
          pass (0 is stale or a wrong sequence, the others a wrong sequence: no adoption while the
          genuine sender is live)
  values  share of the raw value space (2^n per signal) passing the value checks, mean over the
          d = 1..max_delta counter steps after a typical last value (x = (1, -1), u = 5, Cycle and
          Step 1000, Overruns 0):
            PlantState        X1, X2 each within its limits and d x dx_rate x Ts of the last, not the NaN marker
            ActuatorCommand   Cycle advanced by d..d + max_skipped_cycles (101 / 2^16); safe flag (1/2)
                              exempts U, else U within its limits and d x du_rate x Ts of the last
            FaultTruth        Step = last + d (2^-24); F not the NaN marker
            ControllerStatus  Mode in the value table (4 / 16); FaultEstimate, S not the NaN marker;
                              Overruns in last..last + max_skipped_cycles (101 / 2^n)
          Flags, AckAlive and reserved bits are never checked."""


def scenario(profile: str) -> Scenario:
    sc = load_scenario(SEC52)
    return replace(sc, hil=replace(sc.hil, e2e_profile=profile))


def genuine(kind: str, k: int):
    """The k-th frame value of a typical genuine stream (Sec. 5.2 scale; counters advance)."""
    return {
        "plant_state": lambda: PlantState(1.0, -1.0),
        "actuator_command": lambda: ActuatorCommand(5.0, k & 0xF, 1000 + k),
        "fault_truth": lambda: FaultTruth(0.5, 1000 + k),
        "controller_status": lambda: ControllerStatus("RUN", 0.5, 0.1, 0),
    }[kind]()


# ----------------------------------------------------------------------------- computed


def fraction_within(sig: ValueSignal, low: float, high: float) -> float:
    """Share of the signal's 2^n raw values whose physical value lies in [low, high] (the
    NaN marker never passes)."""
    lo = max(sig.raw_min, math.ceil(low / sig.scale - 1e-9))
    hi = min(sig.raw_max, math.floor(high / sig.scale + 1e-9))
    return max(0, hi - lo + 1) / 2**sig.bits


def not_nan(sig: ValueSignal) -> float:
    return 1 - 2.0**-sig.bits


def value_fraction(layout: FrameLayout, p: PlausibilitySettings, kind: str, d: int) -> float:
    """Share of the random frame's value bits that pass the value checks, ``d`` counter steps
    after the typical last value (Flags, AckAlive and reserved bits are never checked)."""
    prev = genuine(kind, 0)
    if kind == "plant_state":
        out = 1.0
        for sig, lim, step, last in (
            (layout.x1, p.x1, p.per_sample("dx1_rate"), prev.x1),
            (layout.x2, p.x2, p.per_sample("dx2_rate"), prev.x2),
        ):
            out *= fraction_within(sig, max(lim[0], last - d * step), min(lim[1], last + d * step))
        return out
    if kind == "actuator_command":
        cycle = layout.messages[kind].get_signal_by_name("Cycle").length
        gaps = (p.max_skipped_cycles + 1) / 2**cycle  # Cycle advances by d .. d + max_skipped_cycles
        du = p.per_sample("du_rate")
        u_ok = fraction_within(layout.u, max(p.u[0], prev.u - d * du), min(p.u[1], prev.u + d * du))
        return gaps * (0.5 * not_nan(layout.u) + 0.5 * u_ok)  # Flags bit1 (safe) exempts u
    if kind == "fault_truth":
        step = layout.messages[kind].get_signal_by_name("Step").length
        return not_nan(layout.f) * 2.0**-step  # Step must be exactly the last + d
    mode = layout.messages[kind].get_signal_by_name("Mode").length
    overruns = min(layout.overruns_max, prev.overruns + p.max_skipped_cycles) - prev.overruns + 1
    return (
        len(layout.mode_raw) / 2**mode
        * not_nan(layout.fault_estimate)
        * not_nan(layout.s)
        * overruns / (layout.overruns_max + 1)
    )  # fmt: skip


@dataclass(frozen=True)
class Computed:
    crc: float
    window: float
    values: float  # mean over the accepted counter steps

    @property
    def p(self) -> float:
        return self.crc * self.window * self.values


def computed(profile: str, kind: str, lockstep: bool) -> Computed:
    sc = scenario(profile)
    layout = frame_layout(sc.hil.dbc_path)
    max_delta = receive_settings(sc, lockstep, KINDS).sequence[kind].max_delta
    values = [value_fraction(layout, sc.hil.plausibility, kind, d) for d in range(1, max_delta + 1)]
    return Computed(2.0**-layout.crc.algorithm.width, max_delta / COUNTER_MODULO, statistics.fmean(values))


# ----------------------------------------------------------------------------- measured


def _table(crc: CrcField) -> np.ndarray:
    # For a CRC without reflection, one byte fed to a zero register gives its table entry.
    return np.array([crc.algorithm.update(0, bytes((b,))) for b in range(256)], dtype=np.uint32)


def numpy_crc(crc: CrcField, data_id: int, frames: np.ndarray) -> np.ndarray:
    """The layout's CRC of each row of ``frames`` (n x 8 uint8), vectorised."""
    alg = crc.algorithm
    table, shift, mask = _table(crc), alg.width - 8, (1 << alg.width) - 1
    reg = np.full(len(frames), alg.update(alg.init, bytes((data_id & 0xFF, data_id >> 8))), dtype=np.uint32)
    for i in crc.covered:
        reg = ((reg << 8) & mask) ^ table[((reg >> shift) ^ frames[:, i]) & 0xFF]
    return reg ^ alg.xor_out


def carried_crc(crc: CrcField, frames: np.ndarray) -> np.ndarray:
    out = np.zeros(len(frames), dtype=np.uint32)
    for k, i in enumerate(range(crc.first, crc.end)):
        out |= frames[:, i].astype(np.uint32) << (8 * k)
    return out


class LiveReceiver:
    """A receiver that has just accepted a genuine frame of ``kind``: random frames arrive now.

    ``counts`` are those of the random frames only: ``Decoder.stats`` less what the genuine
    frames of each synchronisation added.
    """

    def __init__(self, profile: str, kind: str, lockstep: bool):
        self.sc = scenario(profile)
        self.kind, self.lockstep = kind, lockstep
        self.layout = frame_layout(self.sc.hil.dbc_path)
        self.enc = Encoder(self.sc.hil.frame_ids(), self.sc.hil.dbc_path)
        self.can_id = getattr(self.enc.ids, kind)
        self._done: dict[str, int] = {}
        self._k = 0
        self._sync()

    def _sync(self) -> None:
        if self._k:
            self._done = self.counts
        rs = receive_settings(self.sc, self.lockstep, KINDS)
        self.dec = Decoder(self.sc.hil.frame_ids(), self.sc.hil.dbc_path, rs.sequence, rs.plausibility)
        period = self.sc.hil.resend_interval if self.lockstep else self.sc.ts
        for i in range(3):  # a new sequence needs sync_frames (2) of them; the third is in sequence
            self.now = i * period
            frame = self.enc.encode(genuine(self.kind, self._k))
            self._k += 1
            last = self.dec.decode(frame.arbitration_id, frame.data, now=self.now)
        if last.status != "OK":
            raise SystemExit(f"the genuine {self.kind} stream did not synchronise: {last}")
        self._baseline = dict(self.dec.stats)

    @property
    def counts(self) -> dict[str, int]:
        return {
            reason: self._done.get(reason, 0) + count - self._baseline[reason]
            for reason, count in self.dec.stats.items()
        }

    def feed(self, frames: list[bytes]) -> None:
        """Decode random frames; an accepted one became the reference, so start anew from a genuine one."""
        decode, can_id, now = self.dec.decode, self.can_id, self.now
        for data in frames:
            if decode(can_id, data, now=now).ok:
                self._sync()
                decode = self.dec.decode


def random_frames(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, size=(n, 8), dtype=np.uint8)


def as_bytes(frames: np.ndarray) -> list[bytes]:
    buf = frames.tobytes()
    return [buf[j : j + 8] for j in range(0, len(buf), 8)]


def later_stages(profile: str, kind: str, lockstep: bool, n: int, seed: int) -> dict[str, int]:
    """Counts of ``n`` random frames given a valid CRC, fed to a live receiver."""
    live = LiveReceiver(profile, kind, lockstep)
    crc, data_id = live.layout.crc, live.layout.messages[kind].frame_id
    rng = np.random.default_rng(seed)
    for start in range(0, n, 10**5):
        frames = random_frames(rng, min(10**5, n - start))
        crcs = numpy_crc(crc, data_id, frames)
        for k, i in enumerate(range(crc.first, crc.end)):
            frames[:, i] = (crcs >> (8 * k)) & 0xFF
        live.feed(as_bytes(frames))
    return {**live.counts, "n": n}


def random_stream(profile: str, kind: str, n: int, seed: int) -> dict:
    """``n`` purely random frames on ``kind``'s id, end to end, at both receivers.

    A numpy CRC (checked against the codec's on 10^4 frames) finds the frames that pass
    the CRC; those go to ``Decoder.decode``. So do all frames of the first chunk, to see
    that the decoder refuses exactly the others as ``bad_crc``.
    """
    layout = frame_layout(PROFILES[profile])
    crc, data_id = layout.crc, layout.messages[kind].frame_id
    live = {mode: LiveReceiver(profile, kind, lockstep) for mode, lockstep in MODES.items()}
    rng = np.random.default_rng(seed)
    passed = 0
    for start in range(0, n, 10**6):
        frames = random_frames(rng, min(10**6, n - start))
        crcs = numpy_crc(crc, data_id, frames)
        ok = crcs == carried_crc(crc, frames)
        passed += int(np.count_nonzero(ok))
        if start == 0:
            if [crc.compute(data_id, bytes(row)) for row in frames[:10_000]] != crcs[:10_000].tolist():
                raise SystemExit(f"numpy CRC differs from the codec's ({profile})")
            head = 10**5
            for receiver in live.values():
                receiver.feed(as_bytes(frames[:head]))
                if receiver.counts["bad_crc"] != head - np.count_nonzero(ok[:head]):
                    raise SystemExit(f"Decoder.decode and the numpy CRC disagree ({profile}, {kind})")
            frames, ok = frames[head:], ok[head:]
        for receiver in live.values():
            receiver.feed(as_bytes(frames[ok]))
    return {"n": n, "crc_pass": passed, **{mode: r.counts["accepted"] for mode, r in live.items()}}


def _run(job: tuple) -> tuple[tuple, object]:
    name, *args = job
    fn = {"random": random_stream, "later": later_stages}[name]
    return job, fn(*args)


# ----------------------------------------------------------------------------- timing


def decode_times(profile: str) -> tuple[float, float]:
    """Median ``Decoder.decode`` time (us) of a genuine frame in sequence and of a random one."""
    sc = scenario(profile)
    rs = receive_settings(sc, False, KINDS)
    enc = Encoder(sc.hil.frame_ids(), sc.hil.dbc_path)
    frames = [enc.encode(PlantState(1.0 + 1e-3 * i, -1.0)) for i in range(20_000)]
    rand = [os.urandom(8) for _ in range(20_000)]

    def median_us(items, dec):
        times = []
        clock = time.perf_counter_ns
        for i, data in enumerate(items):
            t0 = clock()
            dec.decode(enc.ids.plant_state, data, now=i * sc.ts)
            times.append(clock() - t0)
        return statistics.median(times) / 1e3

    genuine_us = median_us(
        [f.data for f in frames], Decoder(sc.hil.frame_ids(), sc.hil.dbc_path, rs.sequence, rs.plausibility)
    )
    random_us = median_us(rand, Decoder(sc.hil.frame_ids(), sc.hil.dbc_path, rs.sequence, rs.plausibility))
    return genuine_us, random_us


# ----------------------------------------------------------------------------- report


def upper95(k: int) -> float:
    """A conservative 95 % upper bound of a Poisson count k (3 for k = 0)."""
    return k + 1.96 * math.sqrt(k) + 3


def sci(x: float) -> str:
    if x == 0:
        return "0"
    m, e = f"{x:.2e}".split("e")
    return f"{m}e{int(e)}"


def markdown(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="10x fewer frames (a smoke test)")
    args = ap.parse_args()
    scale = 10 if args.quick else 1
    n_random, n_later = 10**7 // scale, 10**6 // scale
    t_start = time.perf_counter()

    timing = {profile: decode_times(profile) for profile in PROFILES}  # before the pool loads the cores
    jobs: list[tuple] = []
    for p_index, profile in enumerate(PROFILES):
        for k_index, kind in enumerate(KINDS):
            seed = 1000 * p_index + 10 * k_index
            jobs.append(("random", profile, kind, n_random, seed))
            jobs += [
                ("later", profile, kind, lockstep, n_later, seed + 1 + lockstep)
                for lockstep in MODES.values()
            ]
    with multiprocessing.Pool(os.cpu_count() or 1) as pool:
        results = dict(pool.imap_unordered(_run, jobs))
    random_ = {(j[1], j[2]): r for j, r in results.items() if j[0] == "random"}
    later = {(j[1], j[2], j[3]): r for j, r in results.items() if j[0] == "later"}

    rows, breakdown, verdict = [], [], {}
    reasons = ("non_finite", "invalid_value", "implausible", "stale", "wrong_sequence", "sync", "accepted")
    for profile in PROFILES:
        for kind in KINDS:
            rnd = random_[profile, kind]
            rate_crc = rnd["crc_pass"] / rnd["n"]
            for mode, lockstep in MODES.items():
                c = computed(profile, kind, lockstep)
                r = later[profile, kind, lockstep]
                rate_later = r["accepted"] / r["n"]
                upper = rate_crc * upper95(r["accepted"]) / r["n"]
                verdict[profile, kind, mode] = upper <= GOAL
                rows.append(
                    [
                        *(profile, kind, mode, f"2^-{round(-math.log2(c.crc))}", f"{c.window:.4f}"),
                        *(
                            sci(c.values),
                            f"**{sci(c.p)}**",
                            sci(rate_crc),
                            f"{r['accepted']} = {sci(rate_later)}",
                        ),
                        *(f"**{sci(rate_crc * rate_later)}**", sci(upper), str(rnd[mode])),
                        "holds" if upper <= GOAL else "MISSED",
                    ]
                )
                breakdown.append([profile, kind, mode, *(str(r.get(x, 0)) for x in reasons)])

    print("E2E profiles: probability that a random frame is accepted while a genuine stream is live\n")
    head = ["profile", "frame", "receiver", "CRC", "window", "values", "computed", "CRC pass"]
    head += [
        f"later stages of {n_later:.0e}",
        "measured",
        "<= (95 %)",
        f"accepted of {n_random:.0e}",
        "goal 1e-6",
    ]
    print(markdown(head, rows))
    print("\n" + LEGEND)
    print(
        f"\nCRC pass: of {n_random:.0e} random frames per kind; later stages: accepted of {n_later:.0e} random"
        " frames given a valid CRC;\nmeasured = their product, with its 95 % upper bound; the last count is"
        f" end to end, of the {n_random:.0e} random frames.\n"
    )
    print("Where the random frames with a valid CRC were rejected (counts):\n")
    print(markdown(["profile", "frame", "receiver", *reasons], breakdown))
    print("\nDecoder.decode per frame (median of 20000, real-time receiver, PlantState):\n")
    print(
        markdown(
            ["profile", "genuine frame (accepted)", "random frame (bad CRC)"],
            [[profile, f"{g:.1f} us", f"{r:.1f} us"] for profile, (g, r) in timing.items()],
        )
    )
    for profile in PROFILES:
        missed = [f"{k} ({m})" for (p, k, m), ok in verdict.items() if p == profile and not ok]
        print(
            f"\ngoal <= 1e-6 ({profile}): "
            + ("holds for every kind and receiver" if not missed else "missed for " + ", ".join(missed)),
            end="",
        )
    print(f"\n({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
