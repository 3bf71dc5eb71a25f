"""A babbling third node: random frames on chosen CAN ids at a fixed rate (for tests).

    python -m tests.flood --bus udp --ids 0x120,0x121 --rate 2000 --duration 12 --seed 1

Each id gets ``rate`` frames per second of 8 random bytes, spread evenly; a seeded
generator makes the flood repeatable. Prints how many frames it sent.
"""

from __future__ import annotations

import argparse
import random
import time

import can

from hil.links.can.bus import open_bus, parse_bus_spec


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bus", default="udp")
    p.add_argument("--ids", default="0x120,0x121", help="comma-separated CAN ids")
    p.add_argument("--rate", type=float, default=2000.0, help="frames per second on each id")
    p.add_argument("--duration", type=float, default=10.0, help="s")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    ids = [int(x, 0) for x in args.ids.split(",")]
    rng = random.Random(args.seed)
    bus = open_bus(parse_bus_spec(args.bus))
    period = 1.0 / (args.rate * len(ids))
    sent = 0
    start = time.monotonic()
    try:
        while (now := time.monotonic()) < start + args.duration:
            due = int((now - start) / period) + 1  # frames due by now: catch up after a stall
            while sent < due:
                can_id = ids[sent % len(ids)]
                bus.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=rng.randbytes(8)))
                sent += 1
            time.sleep(max(0.0, start + sent * period - time.monotonic()))
    finally:
        bus.shutdown()
    print(f"flood: sent {sent} frames on {', '.join(f'0x{i:X}' for i in ids)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
