"""The ``--bus`` option and the ones that go with it, both ways: parser arguments in, child
arguments out. Kept free of python-can, so that ``hil --help`` and ``hil sim`` do not import it."""

from __future__ import annotations

import argparse
from typing import Any


def add_bus_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """``--bus``, ``--bitrate``, ``--fd``, ``--data-bitrate``, ``--no-filter`` (see ``hil.links.can.bus``)."""
    p.add_argument(
        "--bus",
        default=default,
        metavar="BUS",
        help="INTERFACE:CHANNEL for any python-can interface (socketcan:can0, pcan:PCAN_USBBUS1, "
        "kvaser:0, slcan:/dev/ttyACM0, socketcand:CHANNEL@HOST[:PORT]); INTERFACE alone or "
        "config[:CONTEXT] to use python-can's configuration; auto (vcan0 if present, else "
        "in-process virtual), udp[:GROUP] (private network namespace only) or virtual[:NAME]; "
        "mavlink[:ENDPOINT] for MAVLink 2 (ENDPOINT a pymavlink connection string: udpin:HOST:PORT, "
        "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, /dev/ttyUSB0,921600; default plant "
        "udpout:127.0.0.1:14560, controller udpin:127.0.0.1:14560; for hil run the controller's); "
        f"default {default}",
    )
    p.add_argument("--bitrate", type=int, metavar="N", help="bit/s, passed to python-can as bitrate=N")
    p.add_argument("--fd", action="store_true", help="open the bus for CAN FD (frames stay classic CAN)")
    p.add_argument("--data-bitrate", type=int, metavar="N", help="with --fd: bit/s of the CAN FD data phase")
    mav = p.add_argument_group("MAVLink (--bus mavlink)")
    mav.add_argument(
        "--gcs",
        metavar="ENDPOINT",
        help="where the vehicle (plant) mirrors HEARTBEAT and ATTITUDE for a ground station "
        "(default udpout:127.0.0.1:14550, where QGroundControl and MAVProxy listen)",
    )
    mav.add_argument("--no-gcs", action="store_true", help="no ground-station mirror")
    mav.add_argument(
        "--insecure",
        action="store_true",
        help="allow an endpoint that is not loopback on an unsigned link (anyone on that network "
        "could then send states or commands)",
    )
    p.add_argument(
        "--no-filter",
        action="store_true",
        help="read (and log) every frame on the bus, not only the ids this node consumes",
    )


def bus_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options ``add_bus_arguments`` parsed, as ``hil.links.can.bus.parse_bus_spec`` keywords."""
    return {
        "bitrate": args.bitrate,
        "fd": args.fd,
        "data_bitrate": args.data_bitrate,
        "kernel_filter": not args.no_filter,
    }


def option_arguments(
    bitrate: int | None, fd: bool, data_bitrate: int | None, kernel_filter: bool
) -> list[str]:
    """The command-line arguments that give those options back (for a child process)."""
    args = []
    if bitrate is not None:
        args += ["--bitrate", str(bitrate)]
    if fd:
        args.append("--fd")
    if data_bitrate is not None:
        args += ["--data-bitrate", str(data_bitrate)]
    if not kernel_filter:
        args.append("--no-filter")
    return args
