"""``hil probe``: bring-up of a real bus; listens without sending and says what is on it."""

from __future__ import annotations

import argparse
import json
import math
import sys

from hil.cli.common import CONFIG_HELP
from hil.errors import UserError
from hil.exitcodes import FAILED, OK

DEFAULT_DURATION = 5.0  # s
MAX_DURATION = 3600.0  # s


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "probe",
        help="bring-up: listen to a bus (never send), report ids, rates, E2E",
        description="Open the bus as the nodes do and listen for --duration s without sending anything "
        "(no data, error or remote frames; no filters). Report every id seen with its rate and DLCs; "
        "which messages of the frame layout (the scenario's [hil.dbc] or built-in DBC; without CONFIG "
        "the default layout) are present, invalid or missing, with their E2E status (CRC ok/bad, alive "
        "counter in sequence/repeated/jumps); the bus timestamps' clock against the host's (offset, "
        "drift in ppm, frames sharing one stamp), and the interface's state and error counters where "
        "python-can reports them (SocketCAN: read from 'ip -details -statistics link show'). Exit 0 "
        "when every message the role needs is present, 1 when one is missing (named on stderr), 2 on "
        "a usage or bus error. A real bus still gets ACKs from the controller's hardware: for a node "
        "that is silent on the wire, set the interface listen-only "
        "(ip link set can0 type can bitrate N listen-only on).",
    )
    p.add_argument("config", nargs="?", help=CONFIG_HELP + "; default: the built-in layout")
    p.add_argument(
        "--bus",
        required=True,
        metavar="BUS",
        help="as for hil run: INTERFACE:CHANNEL (socketcan:can0, pcan:PCAN_USBBUS1, kvaser:0, ...), "
        "INTERFACE, config[:CONTEXT], auto, udp[:GROUP] or virtual[:NAME]",
    )
    p.add_argument("--bitrate", type=int, metavar="N", help="bit/s, passed to python-can as bitrate=N")
    p.add_argument("--fd", action="store_true", help="open the bus for CAN FD")
    p.add_argument("--data-bitrate", type=int, metavar="N", help="with --fd: bit/s of the data phase")
    p.add_argument(
        "--duration",
        type=float,
        default=DEFAULT_DURATION,
        metavar="S",
        help=f"how long to listen, in s (default {DEFAULT_DURATION:g}, at most {MAX_DURATION:g})",
    )
    p.add_argument(
        "--role",
        choices=("controller", "plant", "both"),
        default="both",
        help="what must be on the bus: controller: PlantState (what a controller needs); plant: "
        "ActuatorCommand; both (default): every message the layout carries",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (keys: docs/buses.md)")
    p.set_defaults(func=command)


def _check(args: argparse.Namespace) -> None:
    d = args.duration
    if not (math.isfinite(d) and 0 < d <= MAX_DURATION):
        raise UserError(f"--duration must be > 0 and <= {MAX_DURATION:g} s, got {d:g}")
    if args.bus.partition(":")[0] == "mavlink":
        raise UserError(f"--bus {args.bus}: hil probe listens on CAN buses (python-can), not MAVLink links")


def command(args: argparse.Namespace) -> int:
    _check(args)
    from hil.links.can.bus import open_bus, parse_bus_spec
    from hil.links.can.codec import DEFAULT_DBC
    from hil.links.can.probe import probe

    layout, ids = DEFAULT_DBC, None
    if args.config is not None:
        from hil.scenario.config import load_scenario

        sc = load_scenario(args.config)
        layout, ids = sc.hil.layout, sc.hil.frame_ids()
    spec = parse_bus_spec(
        args.bus, bitrate=args.bitrate, fd=args.fd, data_bitrate=args.data_bitrate, kernel_filter=False
    )
    if spec.notice:
        print(spec.notice, file=sys.stderr)
    bus = open_bus(spec)
    try:
        report = probe(
            bus,
            args.duration,
            layout=layout,
            ids=ids,
            role=args.role,
            name=str(spec),
            interface=spec.interface,
            channel=spec.channel,
        )
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        print(render(report))
    for m in report.missing:
        print(f"hil: missing: {m.problem(report.duration_s)}", file=sys.stderr)
    return OK if report.ok else FAILED


def _rate(rate: float | None) -> str:
    return f"{rate:8.1f}/s" if rate is not None else "       -  "


def _id(can_id: int, extended: bool) -> str:
    return f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"


def render(r) -> str:
    """The text report of a ``hil.links.can.probe.ProbeReport``."""
    lines = [
        f"hil probe: {r.bus}, {r.duration_s:g} s, {r.frames} frames"
        + (f" ({r.frames / r.duration_s:.1f}/s)" if r.duration_s > 0 else ""),
        f"layout: {r.layout}",
        "",
        "ids seen:" if r.ids else "ids seen: none",
    ]
    names = {m.kind: m.value for m in r.messages.values()}
    for i in r.ids:
        what = names.get(i.kind, "") if i.kind else "(not in the layout)"
        extra = f", {i.remote} remote" if i.remote else ""
        dlc = ",".join(map(str, i.dlc))
        lines.append(
            f"  {_id(i.id, i.extended):<10}  {what:<20} {_rate(i.rate_hz)}  dlc {dlc:<5} {i.frames} frames{extra}"
        )
    lines += ["", f"messages (required: {', '.join(r.required) or 'none'}):"]
    for m in r.messages.values():
        mark = "present" if m.status == "present" else m.status.upper()
        head = f"  {m.value:<17} {_id(m.id, m.extended):<10}  {mark:<8}"
        if not m.frames:
            lines.append(head + ("   (required)" if m.required else ""))
            continue
        parts = [f"{m.frames} frames"]
        if m.e2e:
            c = m.counter
            parts.append(f"CRC ok {m.crc_ok} bad {m.crc_bad}")
            parts.append(f"counter {c.in_sequence} in sequence, {c.repeated} repeated, {c.jumps} jumps")
        else:
            parts.append("no E2E in the layout")
        if m.wrong_length:
            parts.append(f"{m.wrong_length} wrong length")
        parts += [f"{n} {reason}" for reason, n in m.refused.items()]
        lines.append(head + " " + "; ".join(parts))
    c = r.clock
    lines.append("")
    if not c.stamps:
        lines.append("clock: the interface gives no timestamps")
    else:
        drift = f"drift {c.drift_ppm:+.1f} ppm" if c.drift_ppm is not None else "drift - (window under 0.5 s)"
        lines.append(
            f"clock: bus stamps - host: offset {c.offset_s:+.6f} s, {drift}, spread {c.spread_ms:.3f} ms "
            f"over {c.span_s:.1f} s ({c.points} points); batching: {c.batched} frames share a stamp "
            f"(largest batch {c.largest_batch}); {c.backwards} stamps backwards"
        )
    lines.append(_interface(r.interface))
    errors = {k: n for k, n in r.error_frames.items() if n}
    if errors:
        lines.append(
            "error frames: "
            + ", ".join(f"{k} {n}" for k, n in errors.items())
            + (f" (last: {r.last_error_frame})" if r.last_error_frame else "")
        )
    else:
        lines.append("error frames: none")
    if r.receive_errors:
        lines.append(f"receive errors: {r.receive_errors} (the interface was down)")
    return "\n".join(lines)


def _interface(i) -> str:
    parts = [f"python-can state {i.state}"] if i.state else []
    ip = i.ip_link
    if ip:
        link = f"link {ip.get('link_state', '?')}"
        if "qlen" in ip:
            link += f", qlen {ip['qlen']}"
        parts.append(link)
        if "can_state" in ip:
            can = f"can state {ip['can_state']}"
            if "berr_tx" in ip:
                can += f" (berr-counter tx {ip['berr_tx']} rx {ip['berr_rx']})"
            if ip.get("listen_only"):
                can += ", listen-only"
            parts.append(can)
        if "bitrate" in ip:
            parts.append(f"bitrate {ip['bitrate']}")
        if "can_stats" in ip:
            parts.append(" ".join(f"{k} {v}" for k, v in ip["can_stats"].items()))
        for way in ("rx", "tx"):
            if way in ip:
                s = ip[way]
                shown = {k: v for k, v in s.items() if k not in ("bytes", "mcast")}
                parts.append(f"{way} " + " ".join(f"{k} {v}" for k, v in shown.items()))
    text = "interface: " + (", ".join(parts) if parts else "no state reported")
    return text + (f" ({i.note})" if i.note else "")
