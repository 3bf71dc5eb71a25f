#!/usr/bin/env python3
"""Write a .tlog by hand with known message counts; print the expected counts as one JSON line.

A .tlog record is an 8-byte big-endian UNIX timestamp in microseconds, then the raw MAVLink
packet. Records are interleaved by time: HEARTBEAT 1 Hz from sys1/comp1, ATTITUDE 100 Hz,
HIL_STATE_QUATERNION 100 Hz from sys1/comp1 and HIL_ACTUATOR_CONTROLS 100 Hz from sys1/comp191,
for --seconds seconds (default 2: 2 + 200 + 200 + 200 records). --sign KEYHEX signs every packet.

    python3 make_tlog.py OUT.tlog [--seconds S] [--sign KEYHEX]
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

START_US = 1_700_000_000_000_000  # 2023-11-14T22:13:20Z


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--seconds", type=int, default=2)
    ap.add_argument("--sign", metavar="KEYHEX")
    args = ap.parse_args()

    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    controller = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    if args.sign:
        for link_id, mav in enumerate((vehicle, controller)):
            mav.signing.secret_key = bytes.fromhex(args.sign)
            mav.signing.link_id = link_id
            mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            mav.signing.sign_outgoing = True
    counts: dict[str, int] = {}
    with open(args.out, "wb") as f:

        def put(t_us: int, mav, msg) -> None:
            f.write(struct.pack(">Q", t_us) + msg.pack(mav))
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1

        for tick in range(args.seconds * 100):  # 10 ms ticks
            t_us = START_US + tick * 10_000
            ms = tick * 10
            if tick % 100 == 0:
                put(t_us, vehicle, vehicle.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                            0, 0, mavlink2.MAV_STATE_STANDBY))
            put(t_us + 100, vehicle, vehicle.attitude_encode(ms, 0.01 * tick, 0.0, 0.3, 0.0, 0.0, 0.0))
            put(t_us + 200, vehicle, vehicle.hil_state_quaternion_encode(
                t_us, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, tick, -tick, 0, 0, 0, 0, 0, 0, 0, 0, -981))
            put(t_us + 900, controller, controller.hil_actuator_controls_encode(
                t_us, [0.001 * (tick % 500)] * 16, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, 0))
    print(json.dumps(dict(sorted(counts.items()))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
