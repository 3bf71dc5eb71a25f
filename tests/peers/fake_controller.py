#!/usr/bin/env python3
"""A fake controller for router tests: answers each HIL_STATE_QUATERNION with HIL_ACTUATOR_CONTROLS.

sysid 1 / compid 191, MAVLink 2. Binds --bind (default 127.0.0.1:14561, the port a router's
``--out=udpout:127.0.0.1:14561`` sends to) and replies to whoever sent the state, with
time_usec echoed, ``flags`` = its own CLOCK_MONOTONIC send time in us and controls =
fake_plant.controls_for(time_usec). It checks each state's fields against
fake_plant.state_fields(lat) (altered = a field differs) and that the sender is sys1/comp1.

Runs for --duration seconds, then prints one JSON line: states received, altered, gaps in k,
every other message type that reached it with its source (e.g. a router's own HEARTBEAT), and,
with --sign KEYHEX, how many states carried a signature valid for that key (signing passes a
router untouched if all do) -- its replies are then signed too (link id 2).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fake_plant import CONTROL_MODE, controls_for, f32, sign_setup, state_fields


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def _same(got, want) -> bool:
    if isinstance(want, list):
        return all(_same(g, w) for g, w in zip(got, want, strict=True))
    if isinstance(want, float):
        return got == f32(want)
    return got == want


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bind", default="127.0.0.1:14561")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--sign", metavar="KEYHEX")
    args = ap.parse_args(argv)
    if _hostport(args.bind)[0] not in ("127.0.0.1", "localhost"):
        ap.error("MAVLink stays on 127.0.0.1")

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(_hostport(args.bind))
    sock.settimeout(0.05)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.robust_parsing = True
    if args.sign:
        sign_setup(mav, args.sign, 2)

    states = altered = wrong_src = signed_ok = unsigned = gaps = 0
    last_k = None
    other: dict[str, int] = {}
    other_src: set[str] = set()
    senders: set[str] = set()
    end = time.monotonic() + args.duration
    while time.monotonic() < end:
        try:
            data, peer = sock.recvfrom(65535)
        except (TimeoutError, ConnectionRefusedError):
            continue
        for m in mav.parse_buffer(data) or []:
            mtype = m.get_type()
            if mtype != "HIL_STATE_QUATERNION":
                other[mtype] = other.get(mtype, 0) + 1
                other_src.add(f"{mtype} from sys{m.get_srcSystem()}/comp{m.get_srcComponent()}")
                continue
            states += 1
            senders.add(f"{peer[0]}:{peer[1]}")
            if m.get_signed():
                signed_ok += 1
            else:
                unsigned += 1
            if (m.get_srcSystem(), m.get_srcComponent()) != (1, 1):
                wrong_src += 1
            k = m.lat
            want = state_fields(k)
            if not all(_same(getattr(m, name), value) for name, value in want.items()):
                altered += 1
            if last_k is not None and k != last_k + 1:
                gaps += 1
            last_k = k
            reply = mav.hil_actuator_controls_encode(m.time_usec, controls_for(m.time_usec), CONTROL_MODE,
                                                     time.monotonic_ns() // 1000)
            with contextlib.suppress(ConnectionRefusedError):
                sock.sendto(reply.pack(mav), peer)
    out = {"role": "fake_controller", "states": states, "altered": altered, "wrong_source": wrong_src,
           "gaps_in_k": gaps, "states_signed_ok": signed_ok, "states_unsigned_or_bad": unsigned,
           "senders": sorted(senders), "other_received": dict(sorted(other.items())),
           "other_sources": sorted(other_src)}
    if args.sign:
        s = mav.signing
        out["signing_rx"] = {"good": s.goodsig_count, "bad": s.badsig_count, "unsigned": s.unsigned_count}
    print(json.dumps(out), flush=True)
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
