"""Encode and decode time per frame kind: the compiled layout (``hil.links.can.compiled``)
against the cantools path (``Encoder(compiled=False)``, ``Decoder(compiled=False)``), in one run.

    python3 benchmarks/bench_codec.py [--profile crc8] [--frames 20000] [--repeats 5]

"encode" is ``Encoder.encode`` (pack, alive counter, CRC, the ``EncodedFrame``); "decode" is
``Decoder.decode`` of frames in counter order (id, length, CRC, unpack, the counter check,
the ``DecodeResult``), the receiver's checks as a node has them (plausibility on). Median of
``--repeats`` runs of ``--frames`` frames each, in microseconds per frame; the load average
is printed with them (the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from hil.links.can.codec import Decoder, Encoder
from hil.links.can.profiles import PROFILES
from hil.links.checks.plausibility import PlausibilitySettings
from hil.values import KINDS, ActuatorCommand, ControllerStatus, FaultTruth, PlantState

VALUES = {
    "plant_state": lambda i: PlantState(0.1 + i * 1e-5, -0.2 - i * 1e-5),
    "actuator_command": lambda i: ActuatorCommand(1.5 + i * 1e-4, i & 0xF, i),
    "fault_truth": lambda i: FaultTruth(0.05, i),
    "controller_status": lambda i: ControllerStatus("RUN", 0.01, -0.5, 0),
}


def per_frame(fn, items) -> float:
    t0 = time.perf_counter()
    for item in items:
        fn(item)
    return (time.perf_counter() - t0) / len(items) * 1e6


def measure(profile: str, kind: str, n: int, compiled: bool) -> tuple[float, float]:
    """(encode us, decode us) per frame of ``kind``."""
    dbc = PROFILES[profile]
    values = [VALUES[kind](i) for i in range(n)]
    enc = Encoder(dbc_path=dbc, compiled=compiled)
    t_enc = per_frame(enc.encode, values)
    frames = [f for f in map(Encoder(dbc_path=dbc).encode, values)]
    dec = Decoder(dbc_path=dbc, plausibility=PlausibilitySettings(), compiled=compiled)
    decode = dec.decode
    t_dec = per_frame(lambda f: decode(f.arbitration_id, f.data, False, 0.0), frames)
    assert dec.stats["accepted"] == n, dec.stats
    return t_enc, t_dec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=sorted(PROFILES), default="crc8")
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} (start); profile {args.profile}")
    print(f"{'kind':<18} {'encode cantools':>15} {'compiled':>9} {'x':>5}   {'decode cantools':>15} {'compiled':>9} {'x':>5}")
    for kind in KINDS:
        row = {}
        for compiled in (False, True):
            runs = [measure(args.profile, kind, args.frames, compiled) for _ in range(args.repeats)]
            row[compiled] = (statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs))
        (e0, d0), (e1, d1) = row[False], row[True]
        print(f"{kind:<18} {e0:12.2f} us {e1:6.2f} us {e0 / e1:4.1f}x   {d0:12.2f} us {d1:6.2f} us {d0 / d1:4.1f}x")
    print(f"load average {os.getloadavg()[0]:.2f} (end); median of {args.repeats} x {args.frames} frames")


if __name__ == "__main__":
    main()
