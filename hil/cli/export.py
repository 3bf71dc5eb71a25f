"""``hil export``: a log's cycle records to CSV, its frames to ASC/BLF/candump, its MAVLink packets to tlog."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.cli.common import load_log, writable_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="cycle records to CSV, raw CAN frames to ASC / BLF / candump log, MAVLink packets to tlog",
        description="Export a log for other tools: 'csv' writes the cycle records; 'asc' (Vector ASC), "
        "'blf' (Vector BLF) and 'log' (can-utils candump) write every raw CAN frame through python-can's "
        "own writers, in recorded order; 'tlog' writes the MAVLink packets as a telemetry log "
        "(QGroundControl, MAVProxy, pymavlink's mavlogdump.py, MAVExplorer): each an 8-byte big-endian "
        "microsecond UNIX timestamp (when the bridge read or wrote it), then its bytes, in recorded "
        "order. The tlog holds every packet sent and every packet received, refused ones included "
        "(bad signature, other system, bad value, ...: still packets a reader can decode), but not "
        "the receive rejects that are no packet (garbage, truncated, bad_crc: a tlog cannot mark them "
        "and a reader would lose the next packet over them). A log without CAN frames (for "
        "asc/blf/log) or MAVLink packets (for tlog) is an error, exit 2: nothing is written.",
    )
    p.add_argument("log", metavar="LOG.mcap")
    p.add_argument("--format", required=True, choices=("csv", "asc", "blf", "log", "tlog"))
    p.add_argument("-o", "--out", metavar="FILE", help="output file (default: next to the log)")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.diagnose.export import export_log

    suffix = {"csv": ".csv", "asc": ".asc", "blf": ".blf", "log": ".log", "tlog": ".tlog"}.get(
        args.format, ""
    )
    out = Path(args.out) if args.out else Path(args.log).with_suffix(suffix)
    writable_file("-o" if args.out else "default output", out, [args.log])
    contents = load_log(args.log)  # any record exports, as it is
    export_log(contents, args.format, out)
    if args.format == "csv":
        print(f"wrote {out} ({len(contents.cycles)} cycles)")
    elif args.format == "tlog":
        from hil.diagnose.export import tlog_packets

        n = len(tlog_packets(contents))
        left = len(contents.mavlink) - n
        print(f"wrote {out} ({n} MAVLink packets" + (f"; {left} framing rejects left out)" if left else ")"))
    else:
        print(f"wrote {out} ({len(contents.frames)} frames)")
    return 0
