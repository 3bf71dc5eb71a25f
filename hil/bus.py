"""Opening CAN buses through python-can, with errors a user can act on.

Bus specs on the command line:

* ``socketcan:vcan0``, ``socketcan:can0`` — Linux SocketCAN, the primary target;
* ``udp`` or ``udp:GROUP`` — python-can's ``udp_multicast`` (IPv4 group, hop limit 0,
  so frames never leave the host). Refused unless the process runs in a private
  network namespace with nothing but loopback (see ``tests/netns.sh``);
* ``virtual`` or ``virtual:NAME`` — python-can's in-process bus (threads only);
* ``auto`` — ``socketcan:vcan0`` when that interface exists, else ``virtual``.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

import can

from hil.errors import UserError

UDP_GROUP = "239.74.163.2"
UDP_PORT = 43113
VIRTUAL_CHANNEL = "hil"
SYS_NET = Path("/sys/class/net")

VCAN_HELP = (
    "create it with: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"
)


class BusError(UserError):
    """A bus could not be opened or failed while running."""


@dataclass(frozen=True)
class BusSpec:
    interface: str  # "socketcan", "udp_multicast" or "virtual"
    channel: str
    notice: str = ""  # why "auto" chose what it chose

    def __str__(self) -> str:
        short = {"udp_multicast": "udp"}.get(self.interface, self.interface)
        return f"{short}:{self.channel}"

    @property
    def in_process(self) -> bool:
        return self.interface == "virtual"


def parse_bus_spec(spec: str) -> BusSpec:
    """Turn a ``--bus`` value into a ``BusSpec``; raise ``BusError`` naming the bad value."""
    kind, _, channel = spec.partition(":")
    if kind == "auto" and not channel:
        if (SYS_NET / "vcan0").exists():
            return BusSpec("socketcan", "vcan0")
        return BusSpec(
            "virtual",
            VIRTUAL_CHANNEL,
            notice="hil: no vcan0 interface, using python-can's in-process virtual bus; " + VCAN_HELP,
        )
    if kind == "socketcan":
        if not channel:
            raise BusError(f"bus '{spec}': name the interface, e.g. socketcan:vcan0 or socketcan:can0")
        return BusSpec("socketcan", channel)
    if kind == "udp":
        group = channel or UDP_GROUP
        try:
            multicast = ipaddress.IPv4Address(group).is_multicast  # octets 0..255, no leading zeros
        except ValueError:
            multicast = False
        if not multicast:
            raise BusError(
                f"bus '{spec}': '{group}' is not an IPv4 multicast group (224.0.0.0-239.255.255.255)"
            )
        return BusSpec("udp_multicast", group)
    if kind == "virtual":
        return BusSpec("virtual", channel or VIRTUAL_CHANNEL)
    raise BusError(f"unknown bus '{spec}': expected auto, socketcan:IFACE, udp[:GROUP] or virtual[:NAME]")


def in_private_netns() -> bool:
    """True when this process sees no network interface but loopback."""
    try:
        return sorted(os.listdir(SYS_NET)) == ["lo"]
    except OSError:
        return False


def preflight(spec: BusSpec) -> None:
    """Refuse, without opening anything, a bus that cannot or must not be opened here."""
    if spec.interface == "socketcan" and not (SYS_NET / spec.channel).exists():
        extra = f"; {VCAN_HELP}" if spec.channel.startswith("vcan") else ""
        raise BusError(f"bus '{spec}': no network interface '{spec.channel}'{extra}")
    if spec.interface == "udp_multicast" and not in_private_netns():
        raise BusError(
            f"bus '{spec}': udp multicast is only allowed in a private network namespace with "
            "nothing but loopback (run under tests/netns.sh)"
        )


def open_bus(spec: BusSpec) -> can.BusABC:
    """Open the bus; every failure becomes one ``BusError`` line saying what to do."""
    preflight(spec)
    if spec.interface == "socketcan":
        try:
            return can.Bus(interface="socketcan", channel=spec.channel, fd=False)
        except (OSError, can.CanError) as exc:
            raise BusError(f"bus '{spec}': cannot open SocketCAN interface ({exc})") from None
    if spec.interface == "udp_multicast":
        try:
            return can.Bus(
                interface="udp_multicast", channel=spec.channel, port=UDP_PORT, hop_limit=0, fd=False
            )
        except (OSError, can.CanError, RuntimeError) as exc:
            raise BusError(f"bus '{spec}': cannot open udp multicast bus ({exc})") from None
    try:
        return can.Bus(interface="virtual", channel=spec.channel, receive_own_messages=False)
    except can.CanError as exc:  # pragma: no cover - the virtual bus does not fail to open
        raise BusError(f"bus '{spec}': {exc}") from None
