#!/usr/bin/env python3
"""A fake MAVLink vehicle for a ground-station peer such as MAVSDK, for N seconds.

sysid 1 / compid 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2, common dialect. From a UDP socket it
owns (bound on 127.0.0.1 only) it sends to --to (default 127.0.0.1:14550):

* HEARTBEAT at 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 unless told otherwise),
* ATTITUDE at --rate Hz (100) with roll = roll_of(t), pitch = pitch_of(t), yaw = YAW, where t
  is time_boot_ms / 1000 of that very message, so a receiver can check each value it gets.

It answers what a peer asks of it (--answer full, the default): COMMAND_LONG/COMMAND_INT ->
COMMAND_ACK (ACCEPTED); MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION (148) and
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES -> AUTOPILOT_VERSION too; MAV_CMD_SET_MESSAGE_INTERVAL
for ATTITUDE changes the ATTITUDE rate unless --ignore-interval; PARAM_REQUEST_LIST -> one
PARAM_VALUE; PARAM_REQUEST_READ -> PARAM_VALUE or nothing; TIMESYNC requests are answered.
--answer none answers nothing (to find what a peer really needs). At the end it prints one JSON
line: what it sent and everything it received (count per type, each command with its params).

No environment variables are read or set; only the standard library and pymavlink.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

YAW = 0.3  # rad, constant


def roll_of(t: float) -> float:
    """Roll in rad at time_boot t [s]: 0.5 rad (28.6 deg) amplitude, 0.25 Hz."""
    return 0.5 * math.sin(2.0 * math.pi * 0.25 * t)


def pitch_of(t: float) -> float:
    return -0.2 * math.cos(2.0 * math.pi * 0.1 * t)


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds to run (default 10)")
    ap.add_argument("--to", default="127.0.0.1:14550", help="where to send (default 127.0.0.1:14550)")
    ap.add_argument("--bind", default="127.0.0.1:0", help="own address (default 127.0.0.1, any port)")
    ap.add_argument("--rate", type=float, default=100.0, help="ATTITUDE rate in Hz (default 100)")
    ap.add_argument("--type", type=int, default=mavlink2.MAV_TYPE_QUADROTOR, help="HEARTBEAT type")
    ap.add_argument("--autopilot", type=int, default=mavlink2.MAV_AUTOPILOT_PX4, help="HEARTBEAT autopilot")
    ap.add_argument("--base-mode", type=int, default=mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    ap.add_argument("--answer", choices=["full", "ack", "none"], default="full",
                    help="full: acks + AUTOPILOT_VERSION + params + timesync; ack: COMMAND_ACK only")
    ap.add_argument("--ignore-interval", action="store_true",
                    help="ack SET_MESSAGE_INTERVAL for ATTITUDE but keep --rate")
    ap.add_argument("--verbose", action="store_true", help="print every received non-heartbeat message")
    args = ap.parse_args(argv)

    for host in (_hostport(args.to)[0], _hostport(args.bind)[0]):
        if host not in ("127.0.0.1", "localhost"):
            ap.error("MAVLink stays on 127.0.0.1")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(_hostport(args.bind))
    sock.setblocking(False)
    dest = _hostport(args.to)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=mavlink2.MAV_COMP_ID_AUTOPILOT1)
    mav.robust_parsing = True

    sent: dict[str, int] = {}
    received: dict[str, int] = {}
    commands: list[dict] = []
    first_rx: dict[str, float] = {}
    peers: set[str] = set()

    def send(msg) -> None:
        sock.sendto(msg.pack(mav), dest)
        sent[msg.get_type()] = sent.get(msg.get_type(), 0) + 1

    t0 = time.monotonic()
    boot_ms = lambda: int((time.monotonic() - t0) * 1000)  # noqa: E731
    period = 1.0 / args.rate
    next_att = t0
    next_hb = t0
    end = t0 + args.duration

    def autopilot_version():
        return mav.autopilot_version_encode(
            capabilities=(mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                          | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                          | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
            flight_sw_version=0x01000000, middleware_sw_version=0, os_sw_version=0, board_version=0,
            flight_custom_version=b"\0" * 8, middleware_custom_version=b"\0" * 8,
            os_custom_version=b"\0" * 8, vendor_id=0, product_id=0, uid=0x1111)

    def param_value(index: int = 0):
        return mav.param_value_encode(b"HIL_DUMMY", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32, 1, index)

    def handle(msg, peer) -> None:
        nonlocal period
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            received["BAD_DATA"] = received.get("BAD_DATA", 0) + 1
            return
        received[mtype] = received.get(mtype, 0) + 1
        first_rx.setdefault(mtype, round(time.monotonic() - t0, 3))
        peers.add(f"{peer[0]}:{peer[1]} sys{msg.get_srcSystem()}/comp{msg.get_srcComponent()}")
        if args.verbose and mtype != "HEARTBEAT":
            print(f"{time.monotonic() - t0:7.3f} rx {msg}", file=sys.stderr)
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, 1):
                return
            p = [msg.param1, msg.param2, msg.param3, msg.param4]
            commands.append({"t": round(time.monotonic() - t0, 3), "msg": mtype, "command": msg.command,
                             "name": mavlink2.enums["MAV_CMD"][msg.command].name
                             if msg.command in mavlink2.enums["MAV_CMD"] else "?",
                             "params": [None if math.isnan(x) else round(x, 3) for x in p]})
            if args.answer == "none":
                return
            result = mavlink2.MAV_RESULT_ACCEPTED
            if (msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                    and int(p[0]) == mavlink2.MAVLINK_MSG_ID_ATTITUDE and not args.ignore_interval):
                if p[1] > 0:
                    period = p[1] / 1e6
                elif p[1] == 0:  # default rate
                    period = 1.0 / args.rate
            send(mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            if args.answer == "full" and (
                (msg.command == mavlink2.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                or msg.command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
                send(autopilot_version())
        elif args.answer == "full" and mtype == "PARAM_REQUEST_LIST" and msg.target_system in (0, 1):
            send(param_value())
        elif args.answer == "full" and mtype == "PARAM_REQUEST_READ" and msg.target_system in (0, 1):
            if msg.param_index == 0 or msg.param_id == "HIL_DUMMY":
                send(param_value())
        elif args.answer == "full" and mtype == "TIMESYNC" and msg.tc1 == 0:
            send(mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    while True:
        now = time.monotonic()
        if now >= end:
            break
        while True:
            try:
                data, peer = sock.recvfrom(65535)
            except BlockingIOError:
                break
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send: peer not up yet
                continue
            for msg in mav.parse_buffer(data) or []:
                handle(msg, peer)
        now = time.monotonic()
        try:
            if now >= next_hb:
                send(mav.heartbeat_encode(args.type, args.autopilot, args.base_mode, 0,
                                          mavlink2.MAV_STATE_STANDBY))
                next_hb += 1.0
            if now >= next_att:
                ms = boot_ms()
                t = ms / 1000.0
                send(mav.attitude_encode(ms, roll_of(t), pitch_of(t), YAW, 0.0, 0.0, 0.0))
                next_att += period
                if next_att < now - 0.1:  # fell far behind (or the rate changed): do not burst
                    next_att = now + period
        except ConnectionRefusedError:
            pass  # nobody listening at dest yet
        wake = min(next_hb, next_att, end)
        delay = wake - time.monotonic()
        if delay > 0:
            time.sleep(min(delay, 0.002))

    print(json.dumps({"role": "fake_vehicle", "duration_s": args.duration, "sent": sent,
                      "received": dict(sorted(received.items())), "first_received_s": first_rx,
                      "commands": commands, "peers": sorted(peers),
                      "final_attitude_rate_hz": round(1.0 / period, 2)}))
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
