#!/usr/bin/env python3
"""MAVSDK (the native binding, ``pip install mavsdk`` >= 4) as a ground station: one JSON line.

Listens on --url (default ``udpin://127.0.0.1:14550``; MAVSDK >= 3 wants udpin:// / udpout://,
plain udp:// is deprecated), waits for the first autopilot, its connection state, then
subscribes to telemetry attitude_euler and measures over --window seconds: the rate of updates
in Hz and the largest |roll_deg - degrees(roll_of(timestamp))| against fake_vehicle.roll_of,
where the timestamp is the update's timestamp_us (MAVSDK copies ATTITUDE.time_boot_ms into it).

Note the mavsdk 4 API is not MAVSDK-Python's (mavsdk<4, now ``mavsdk-grpc``): no
``System().connect(system_address=...)`` nor ``drone.core.connection_state()``; here it is
``Mavsdk(Configuration)`` + ``add_any_connection`` + ``first_autopilot`` + ``System.is_connected_state``,
and plugins are built from the system (``TelemetryAsync(system)``).

Exit 0 when an autopilot was found and updates arrived, 1 otherwise (the JSON says why).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fake_vehicle import roll_of


async def probe(args) -> dict:
    from mavsdk import LogLevel, log_subscribe
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    logs: list[str] = []

    def on_log(level, message, _file, _line):
        if level >= LogLevel.WARN or args.verbose:
            logs.append(f"{level.name}: {message}")
        return not args.verbose  # True: keep MAVSDK from printing it itself

    log_subscribe(on_log)
    out: dict = {"role": "mavsdk_probe", "url": args.url}
    t0 = time.monotonic()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        out["mavsdk_version"] = await mavsdk.version()
        try:
            await mavsdk.add_any_connection(args.url)
        except MavsdkConnectionError as e:  # BIND_ERROR: the port is taken (a leftover peer?)
            out.update(ok=False, error=str(e))
            return out
        system = await mavsdk.first_autopilot(timeout_s=args.discover_timeout)
        out["discovered_s"] = round(time.monotonic() - t0, 3)
        if system is None:
            out.update(ok=False, error="no autopilot discovered", logs=logs[-20:])
            return out
        out["system_id"] = await system.get_system_id()
        out["autopilot"] = (await system.autopilot_type()).name
        out["vehicle"] = (await system.vehicle_type()).name
        # is_connected_state() yields on changes only: an already connected system yields nothing.
        while not await system.is_connected():
            await asyncio.sleep(0.05)
        out["connected_s"] = round(time.monotonic() - t0, 3)
        telemetry = TelemetryAsync(system)
        if args.set_rate is not None:
            try:
                await telemetry.set_rate_attitude_euler(args.set_rate)
                out["set_rate"] = {"hz": args.set_rate, "result": "ok"}
            except Exception as e:  # TelemetryError: e.g. the vehicle did not ack
                out["set_rate"] = {"hz": args.set_rate, "result": f"{type(e).__name__}: {e}"}
        stamps: list[float] = []
        pairs: list[tuple[int, float]] = []
        max_err = 0.0
        first_update = None
        sub = telemetry.subscribe_attitude_euler()
        try:
            # The first update starts the window: discovery time is not part of the rate.
            angle = await asyncio.wait_for(sub.__anext__(), timeout=args.discover_timeout)
            first_update = time.monotonic()
            out["first_update_s"] = round(first_update - t0, 3)
            end = first_update + args.window
            while True:
                remaining = end - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    angle = await asyncio.wait_for(sub.__anext__(), timeout=remaining)
                except TimeoutError:
                    break
                stamps.append(angle.timestamp_us / 1e6)
                pairs.append((angle.timestamp_us, angle.roll_deg))
                err = abs(angle.roll_deg - math.degrees(roll_of(angle.timestamp_us / 1e6)))
                max_err = max(max_err, err)
        except TimeoutError:
            pass  # no first update within --discover-timeout: 0 updates, reported below (ok false)
        finally:
            await sub.aclose()
        n = len(stamps)
        out["updates"] = n
        out["window_s"] = args.window
        out["rate_hz"] = round(n / args.window, 2)
        out["distinct_timestamps"] = len(set(stamps))
        out["roll_max_err_deg"] = round(max_err, 6) if n else None
        out["ok"] = n > 0
        out["logs"] = logs[-20:]
        if args.dump:
            with open(args.dump, "w") as fh:
                json.dump(pairs, fh)
    out["total_s"] = round(time.monotonic() - t0, 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default="udpin://127.0.0.1:14550")
    ap.add_argument("--window", type=float, default=5.0, help="measurement window in s (default 5)")
    ap.add_argument("--discover-timeout", type=float, default=10.0)
    ap.add_argument("--set-rate", type=float, default=None,
                    help="call telemetry.set_rate_attitude_euler(HZ) first (the vehicle must ack it)")
    ap.add_argument("--dump", help="write every update's [timestamp_us, roll_deg] to this JSON file")
    ap.add_argument("--verbose", action="store_true", help="let MAVSDK print its own log")
    args = ap.parse_args()
    if "127.0.0.1" not in args.url:
        ap.error("MAVLink stays on 127.0.0.1")
    out = asyncio.run(probe(args))
    print(json.dumps(out), flush=True)
    return 0 if out.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
