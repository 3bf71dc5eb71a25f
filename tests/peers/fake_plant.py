#!/usr/bin/env python3
"""A fake plant for router tests: HIL_STATE_QUATERNION at 100 Hz, expects HIL_ACTUATOR_CONTROLS back.

sysid 1 / compid 1, MAVLink 2, from a UDP socket it owns on 127.0.0.1, sent to --to (default
127.0.0.1:14560, a router's master port, or fake_controller.py directly for a baseline). Message k
carries k in ``lat`` and every other field as a function of k (state_fields), and
``time_usec`` = CLOCK_MONOTONIC in us at sending. fake_controller.py answers each with a
HIL_ACTUATOR_CONTROLS whose time_usec echoes it and whose ``flags`` is its own send time (the
same clock: both run on this machine), so the plant splits the round trip into forward and
return legs.

Prints one JSON line: sent, answered, lost (before the first answer = the router's start-up,
and after it), start-up time to the first answer, latency p50/p99/max per leg in us, replies
whose controls were altered, and every other message that reached it (e.g. the router's own
HEARTBEATs, PARAM_REQUEST_LIST, REQUEST_DATA_STREAM) with its source.

--heartbeat also sends HEARTBEAT 1 Hz (MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_GENERIC);
--sign KEYHEX signs everything it sends (MAVLink 2 signing, link id 1) and counts replies whose
signature checks with that key.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import socket
import struct
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

SIGN_EPOCH = 1420070400  # 2015-01-01, the MAVLink signing epoch


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def state_fields(k: int) -> dict:
    """Every HIL_STATE_QUATERNION field but time_usec, from the counter k (k also goes in lat)."""
    a = 0.001 * k
    return {
        "attitude_quaternion": [math.cos(a), 0.0, 0.0, math.sin(a)],
        "rollspeed": 1e-4 * (k % 1000), "pitchspeed": -1e-4 * (k % 1000), "yawspeed": 0.5,
        "lat": k, "lon": -k, "alt": (k * 10) % 2_000_000_000,
        "vx": k % 30000, "vy": -(k % 30000), "vz": k % 100,
        "ind_airspeed": k % 65535, "true_airspeed": (2 * k) % 65535,
        "xacc": k % 1000, "yacc": -(k % 1000), "zacc": -981,
    }


def controls_for(time_usec: int) -> list[float]:
    """What fake_controller.py puts in HIL_ACTUATOR_CONTROLS.controls for a given time_usec."""
    base = (time_usec % 997) / 997.0 - 0.5
    return [f32(base + 0.01 * i) for i in range(16)]


CONTROL_MODE = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_HIL_ENABLED


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def _pct(values: list[int], q: float) -> int | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def sign_setup(mav, key_hex: str, link_id: int) -> None:
    mav.signing.secret_key = bytes.fromhex(key_hex)
    mav.signing.link_id = link_id
    mav.signing.timestamp = int((time.time() - SIGN_EPOCH) * 1e5)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True  # count them, do not drop them


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--to", default="127.0.0.1:14560")
    ap.add_argument("--bind", default="127.0.0.1:0")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--tail", type=float, default=0.5, help="seconds to wait for answers after the last send")
    ap.add_argument("--heartbeat", action="store_true", help="also send HEARTBEAT at 1 Hz")
    ap.add_argument("--sign", metavar="KEYHEX", help="sign outgoing, check incoming with this 32-byte key")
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
    if args.sign:
        sign_setup(mav, args.sign, 1)

    pending: dict[int, int] = {}  # time_usec -> k
    sent_at: list[int] = []  # time_usec of each send, in order
    fwd, ret, rtt = [], [], []
    answered = altered = dup = signed_ok = unsigned = 0
    first_answer_us = None
    other: dict[str, int] = {}
    other_src: set[str] = set()
    other_first: dict[str, float] = {}

    def now_us() -> int:
        return time.monotonic_ns() // 1000

    t0 = now_us()

    def receive() -> None:
        nonlocal answered, altered, dup, signed_ok, unsigned, first_answer_us
        while True:
            try:
                data, peer = sock.recvfrom(65535)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                continue
            rx = now_us()
            for m in mav.parse_buffer(data) or []:
                mtype = m.get_type()
                if mtype == "HIL_ACTUATOR_CONTROLS":
                    if m.get_signed():
                        signed_ok += 1
                    else:
                        unsigned += 1
                    if m.time_usec not in pending:
                        dup += 1
                        continue
                    pending.pop(m.time_usec)
                    answered += 1
                    if first_answer_us is None:
                        first_answer_us = rx
                    if list(m.controls) != controls_for(m.time_usec) or m.mode != CONTROL_MODE:
                        altered += 1
                    fwd.append(m.flags - m.time_usec)
                    ret.append(rx - m.flags)
                    rtt.append(rx - m.time_usec)
                else:
                    other[mtype] = other.get(mtype, 0) + 1
                    other_first.setdefault(mtype, round((rx - t0) / 1e6, 3))
                    other_src.add(f"{mtype} from sys{m.get_srcSystem()}/comp{m.get_srcComponent()} via {peer[1]}")

    period_us = int(1e6 / args.rate)
    end = t0 + int(args.duration * 1e6)
    next_state = t0
    next_hb = t0
    k = 0
    while True:
        receive()
        t = now_us()
        if t >= end:
            break
        try:
            if args.heartbeat and t >= next_hb:
                sock.sendto(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_GENERIC,
                                                 0, 0, mavlink2.MAV_STATE_ACTIVE).pack(mav), dest)
                next_hb += 1_000_000
            if t >= next_state:
                tu = now_us()
                msg = mav.hil_state_quaternion_encode(tu, **state_fields(k))
                pending[tu] = k
                sent_at.append(tu)
                sock.sendto(msg.pack(mav), dest)
                k += 1
                next_state += period_us
        except ConnectionRefusedError:
            pass  # nothing listening at dest yet: the message is lost, as it should count
        wake = min(next_state, next_hb, end) if args.heartbeat else min(next_state, end)
        select.select([sock], [], [], max(0.0, wake - now_us()) / 1e6)  # answers are timed on arrival
    tail_end = now_us() + int(args.tail * 1e6)
    while now_us() < tail_end and pending:
        select.select([sock], [], [], 0.01)
        receive()

    lost_total = len(pending)
    lost_before = sum(1 for tu in pending if first_answer_us is None or tu < first_answer_us)
    out = {
        "role": "fake_plant", "to": args.to, "duration_s": args.duration, "rate_hz": args.rate,
        "signed": bool(args.sign), "sent": len(sent_at), "answered": answered,
        "lost_total": lost_total, "lost_before_first_answer": lost_before,
        "lost_after_first_answer": lost_total - lost_before,
        "first_answer_s": round((first_answer_us - t0) / 1e6, 4) if first_answer_us else None,
        "altered": altered, "duplicates": dup,
        "replies_signed_ok": signed_ok, "replies_unsigned_or_bad": unsigned,
        "latency_us": {leg: {"p50": _pct(v, 0.5), "p99": _pct(v, 0.99), "max": max(v) if v else None}
                       for leg, v in (("forward", fwd), ("return", ret), ("rtt", rtt))},
        "other_received": dict(sorted(other.items())), "other_first_s": other_first,
        "other_sources": sorted(other_src),
    }
    if args.sign:
        s = mav.signing
        out["signing_rx"] = {"good": s.goodsig_count, "bad": s.badsig_count, "unsigned": s.unsigned_count}
    print(json.dumps(out), flush=True)
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
