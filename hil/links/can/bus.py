"""Opening CAN buses through python-can, with errors a user can act on.

``--bus`` values (the README's "Buses" section shows examples):

* ``INTERFACE:CHANNEL`` — any interface python-can knows: its own and those plugins
  register under the ``can.interface`` entry point (``can.interfaces.BACKENDS``), e.g.
  ``socketcan:can0``, ``pcan:PCAN_USBBUS1``, ``kvaser:0``, ``slcan:/dev/ttyACM0@115200``.
  Exactly that: python-can's configuration is not read, so a ``~/.canrc`` cannot change a
  run that names its bus. socketcand, which also needs a host, is spelled
  ``socketcand:CHANNEL@HOST[:PORT]``;
* ``INTERFACE`` alone — the channel and settings python-can's configuration gives for that
  interface (or the interface's own default channel);
* ``config`` or ``config:CONTEXT`` — whatever python-can's configuration gives
  (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``, the config files'
  ``[default]`` or ``[CONTEXT]`` section);
* short forms: ``udp`` or ``udp:GROUP`` — python-can's ``udp_multicast`` (IPv4 group, hop
  limit 0, so frames never leave the host); ``virtual`` or ``virtual:NAME`` — python-can's
  in-process bus (threads only); ``auto`` — ``socketcan:vcan0`` when that interface
  exists, else ``virtual``.

The rules follow the interface however it was spelled: udp multicast only runs in a private
network namespace with nothing but loopback (see ``tests/netns.sh``), and a virtual bus
means the plant runs in a thread of ``hil run``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import ipaddress
import logging
import os
import re
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.interfaces
import can.util

from hil.errors import UserError
from hil.links.can.busopts import bus_options, option_arguments

UDP_GROUP = "239.74.163.2"
UDP_PORT = 43113
VIRTUAL_CHANNEL = "hil"
SOCKETCAND_PORT = 29536  # socketcand's own default
SYS_NET = Path("/sys/class/net")
OPEN_TIMEOUT = 15.0  # s; socketcand alone retries its connection for 10 s

VCAN_HELP = (
    "create it with: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"
)
HIL_FORMS = "auto, config[:CONTEXT], udp[:GROUP], virtual[:NAME]"

ALIASES = {"udp": "udp_multicast"}  # hil's short names for python-can interfaces
SHORT_NAMES = {interface: short for short, interface in ALIASES.items()}
# The interfaces hil has its own default channel for: a bare name means that, not the config.
DEFAULT_CHANNELS = {"udp_multicast": UDP_GROUP, "virtual": VIRTUAL_CHANNEL}
# Settings hil always uses on these (hop limit 0 keeps multicast on the host; a node must not
# read back its own frames); the options given on the command line come on top.
FIXED_SETTINGS: dict[str, dict[str, Any]] = {
    "udp_multicast": {"port": UDP_PORT, "hop_limit": 0, "fd": False},
    "virtual": {"receive_own_messages": False},
}
# What to check when an interface is there but does not open; a vendor driver otherwise.
OPEN_HINTS = {
    "socketcan": "check that the interface is up (ip link set up IFACE)",
    "socketcand": "check that socketcand runs on that host and serves that channel",
    "udp_multicast": "",
    "virtual": "",
}


class BusError(UserError):
    """A bus could not be opened or failed while running."""


@dataclass(frozen=True)
class BusSpec:
    """A bus to open: a python-can interface and channel, and the options for ``can.Bus``."""

    interface: str  # a python-can interface name: "socketcan", "udp_multicast", "pcan", ...
    channel: Any  # as given after the colon; from the configuration as python-can read it
    notice: str = field(default="", compare=False)  # what "auto" or the configuration chose
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    kernel_filter: bool = True  # nodes read only their own ids (see hil.links.can.port.CanPort)
    # Read from python-can's configuration: the --bus text (which a plant child re-reads in
    # the same environment) and the further settings found there.
    origin: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        if self.origin:
            return self.origin
        return f"{SHORT_NAMES.get(self.interface, self.interface)}:{self.channel}"

    @property
    def in_process(self) -> bool:
        return self.interface == "virtual"

    def describe(self) -> str:
        """``str(self)``, with what the configuration resolved to and the options given."""
        parts = [f"{self.interface}:{self.channel}"] if self.origin else []
        if self.bitrate is not None:
            parts.append(f"bitrate {self.bitrate}")
        if self.fd:
            parts.append("fd" + (f", data bitrate {self.data_bitrate}" if self.data_bitrate else ""))
        if not self.kernel_filter:
            parts.append("no filter")
        return f"{self} ({', '.join(parts)})" if parts else str(self)

    def cli_args(self) -> list[str]:
        """The ``hil plant`` arguments that open this same bus in a child process."""
        return [
            "--bus",
            str(self),
            *option_arguments(self.bitrate, self.fd, self.data_bitrate, self.kernel_filter),
        ]


def spec_from_args(args: argparse.Namespace) -> BusSpec:
    """The ``BusSpec`` of a command line built with ``hil.links.can.busopts.add_bus_arguments``."""
    return parse_bus_spec(args.bus, **bus_options(args))


def known_interfaces() -> str:
    return f"known: {', '.join(sorted(can.interfaces.BACKENDS))} (python-can {can.__version__})"


def parse_bus_spec(
    spec: str,
    *,
    bitrate: int | None = None,
    fd: bool = False,
    data_bitrate: int | None = None,
    kernel_filter: bool = True,
) -> BusSpec:
    """Turn a ``--bus`` value and its options into a ``BusSpec``; raise ``BusError`` naming the bad value."""
    if data_bitrate is not None and not fd:
        raise BusError(
            f"--data-bitrate {data_bitrate} needs --fd (it is the bitrate of the CAN FD data phase)"
        )
    for flag, value in (("--bitrate", bitrate), ("--data-bitrate", data_bitrate)):
        if value is not None and value <= 0:
            raise BusError(f"{flag} must be > 0 bit/s, got {value}")
    options = {"bitrate": bitrate, "fd": fd, "data_bitrate": data_bitrate, "kernel_filter": kernel_filter}
    return dataclasses.replace(_parse(spec), **options)


def _parse(spec: str) -> BusSpec:
    kind, sep, channel = spec.partition(":")
    if kind == "auto" and not sep:
        if (SYS_NET / "vcan0").exists():
            return BusSpec("socketcan", "vcan0")
        return BusSpec(
            "virtual",
            VIRTUAL_CHANNEL,
            notice="hil: no vcan0 interface, using python-can's in-process virtual bus; " + VCAN_HELP,
        )
    if kind == "config":
        return _from_config(spec, context=channel or None)
    interface = ALIASES.get(kind, kind)
    if interface not in can.interfaces.BACKENDS:
        raise BusError(
            f"bus '{spec}': unknown python-can interface '{kind}'; {known_interfaces()}, or {HIL_FORMS}"
        )
    channel = channel or DEFAULT_CHANNELS.get(interface, "")
    if not channel:
        return _from_config(spec, interface=interface)
    bus = BusSpec(interface, channel)
    _check(bus)
    try:
        _channel_keywords(interface, channel)
    except ValueError as exc:
        raise BusError(f"bus '{spec}': {exc}") from None
    return bus


def _configured_interface() -> str | None:
    """The interface python-can's configuration names on its own (None: none, or unknown)."""
    try:
        return can.util.load_config()["interface"]
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError):
        return None


def _from_config(spec: str, context: str | None = None, interface: str | None = None) -> BusSpec:
    """What python-can's configuration gives, for ``interface`` when named, else whole."""
    given = {"interface": interface} if interface else {}
    if interface is not None and _configured_interface() not in (None, interface):
        # The configuration is for another interface: its channel would mean nothing here.
        found: dict[str, Any] = {"interface": interface, "channel": None}
    else:
        try:
            found = dict(can.util.load_config(config=given, context=context))
        except can.CanInterfaceNotImplementedError as exc:
            files = ", ".join(can.util.CONFIG_FILES)
            raise BusError(
                f"bus '{spec}': python-can's configuration names no usable interface ({exc}); set "
                f"CAN_INTERFACE and CAN_CHANNEL, or interface and channel in [{context or 'default'}] "
                f"of {files}; {known_interfaces()}"
            ) from None
        except (ValueError, TypeError) as exc:  # a bad port, state or CAN_CONFIG JSON
            raise BusError(f"bus '{spec}': python-can's configuration is invalid: {exc}") from None
    interface = found.pop("interface")
    channel = found.pop("channel", None)
    if channel is None:
        channel = DEFAULT_CHANNELS.get(interface)
    if interface == "socketcan" and channel is None:
        raise BusError(
            f"bus '{spec}': name the interface, e.g. socketcan:vcan0 or socketcan:can0 "
            "(python-can's configuration gives no channel)"
        )
    bus = BusSpec(
        interface,
        channel,
        notice=f"hil: bus '{spec}': python-can's configuration gives {interface}:{channel}"
        + (f" with {', '.join(f'{k}={v!r}' for k, v in found.items())}" if found else ""),
        origin=spec,
        settings=found,
    )
    _check(bus)
    return bus


def _check(spec: BusSpec) -> None:
    if spec.interface == "udp_multicast":
        group = str(spec.channel)
        try:
            multicast = ipaddress.IPv4Address(group).is_multicast  # octets 0..255, no leading zeros
        except ValueError:
            multicast = False
        if not multicast:
            raise BusError(
                f"bus '{spec}': '{group}' is not an IPv4 multicast group (224.0.0.0-239.255.255.255)"
            )


def _socketcand_keywords(channel: str) -> dict[str, Any]:
    """socketcand serves another host's CAN interfaces over TCP: ``CHANNEL@HOST[:PORT]``."""
    name, _, address = channel.partition("@")
    host, colon, port = address.rpartition(":")
    if not colon:
        host, port = address, str(SOCKETCAND_PORT)
    if not name or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"expected socketcand:CHANNEL@HOST[:PORT] (port 1-65535, default {SOCKETCAND_PORT}), "
            "e.g. socketcand:can0@192.168.1.10"
        )
    return {"channel": name, "host": host, "port": int(port)}


# Interfaces whose command-line channel carries more than python-can's channel argument.
CHANNEL_SPELLINGS: dict[str, Callable[[str], dict[str, Any]]] = {"socketcand": _socketcand_keywords}


def _channel_keywords(interface: str, channel: str) -> dict[str, Any]:
    spelling = CHANNEL_SPELLINGS.get(interface)
    if spelling is not None:
        return spelling(channel)
    # As can.Bus(interface=..., channel="0") does through python-can's configuration loader:
    # "kvaser:0" means channel 0, "vcan0" stays a name.
    return {"channel": can.util.cast_from_string(channel)}


def bus_keywords(spec: BusSpec) -> dict[str, Any]:
    """The keyword arguments ``can.Bus`` gets for ``spec``.

    The channel; what the configuration gave; hil's fixed settings (slcan on ``socket://``: no
    ``sleep_after_open`` unless configured); and ``bitrate``, ``fd``,
    ``data_bitrate`` only when given, so that interfaces which refuse them still open.
    """
    if spec.origin:
        kwargs = {**spec.settings, "channel": spec.channel}
    else:
        kwargs = _channel_keywords(spec.interface, spec.channel)
    kwargs.update(FIXED_SETTINGS.get(spec.interface, {}))
    if spec.interface == "slcan" and str(spec.channel).startswith("socket://"):
        # python-can waits 2 s after opening for a serial adapter to reset; a device on a TCP
        # socket (the firmware, QEMU's UART, an ECU's gateway) has nothing to reset.
        kwargs.setdefault("sleep_after_open", 0)
    if spec.bitrate is not None:
        kwargs["bitrate"] = spec.bitrate
    if spec.fd:
        kwargs["fd"] = True
    if spec.data_bitrate is not None:
        kwargs["data_bitrate"] = spec.data_bitrate
    return kwargs


def in_private_netns() -> bool:
    """True when this process sees no network interface but loopback."""
    try:
        return sorted(os.listdir(SYS_NET)) == ["lo"]
    except OSError:
        return False


def preflight(spec: BusSpec) -> None:
    """Refuse, without opening anything, a bus that cannot or must not be opened here."""
    if spec.interface == "socketcan" and not (SYS_NET / str(spec.channel)).exists():
        extra = f"; {VCAN_HELP}" if str(spec.channel).startswith("vcan") else ""
        raise BusError(f"bus '{spec}': no network interface '{spec.channel}'{extra}")
    if spec.interface == "udp_multicast" and not in_private_netns():
        raise BusError(
            f"bus '{spec}': udp multicast is only allowed in a private network namespace with "
            "nothing but loopback (run under tests/netns.sh)"
        )


class _Collect(logging.Handler):
    """python-can's warnings while a bus opens: often the only word on what is missing."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        message = " ".join(record.getMessage().split())
        if message not in self.messages:  # socketcand logs each of its connection retries
            self.messages.append(message)


def _open_quietly(interface: str, kwargs: dict[str, Any]) -> tuple[can.BusABC, list[str]]:
    """``can.Bus`` in a thread, given ``OPEN_TIMEOUT`` s; python-can's log lines returned.

    A driver may block for good (a serial device that is not an slcan adapter, a host that
    accepts a connection and says nothing): the thread is a daemon, left behind when the
    process exits with the error.
    """
    logger = logging.getLogger("can")
    collect = _Collect()
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["bus"] = can.Bus(interface=interface, ignore_config=True, **kwargs)
        except BaseException as exc:  # reported by the caller, whatever a driver raises
            outcome["error"] = exc

    propagate = logger.propagate
    logger.addHandler(collect)
    logger.propagate = False  # one error line, not python-can's log on stderr as well
    try:
        thread = threading.Thread(target=target, name=f"hil-open-{interface}", daemon=True)
        thread.start()
        thread.join(OPEN_TIMEOUT)
    finally:
        logger.removeHandler(collect)
        logger.propagate = propagate
    if thread.is_alive():
        outcome["error"] = TimeoutError(f"did not open within {OPEN_TIMEOUT:g} s")
    if "error" in outcome:
        raise _OpenFailed(outcome["error"], collect.messages)
    return outcome["bus"], collect.messages


class _OpenFailed(Exception):
    def __init__(self, error: BaseException, logged: list[str]):
        super().__init__(error)
        self.error = error
        self.logged = logged


def _extra_for(interface: str) -> str | None:
    """python-can's pip extra named after ``interface`` (``gs_usb`` -> ``gs-usb``), if any."""
    try:
        extras = importlib.metadata.metadata("python-can").get_all("Provides-Extra") or []
    except importlib.metadata.PackageNotFoundError:
        return None

    def norm(name: str) -> str:
        return re.sub(r"[-_.]+", "-", name).lower()

    return next((e for e in extras if norm(e) == norm(interface)), None)


def _open_error(spec: BusSpec, failed: _OpenFailed) -> BusError:
    exc = failed.error
    detail = " ".join(f"{type(exc).__name__}: {exc}".split())
    if failed.logged:
        detail += f" (python-can: {'; '.join(failed.logged[:3])})"
    extra = _extra_for(spec.interface)
    pip = f' (pip install "python-can[{extra}]" adds its Python part)' if extra else ""
    name = spec.interface
    if isinstance(exc, (can.CanInterfaceNotImplementedError, ImportError)):
        return BusError(
            f"bus '{spec}': python-can's '{name}' interface is not usable here: {detail}; "
            f"install the driver or library it needs{pip}"
        )
    hint = OPEN_HINTS.get(
        name,
        f"check that the device is connected, the channel is right and its vendor driver is installed{pip}",
    )
    return BusError(
        f"bus '{spec}': cannot open python-can's '{name}' interface: {detail}" + (f"; {hint}" if hint else "")
    )


def open_bus(spec: BusSpec) -> can.BusABC:
    """Open the bus; every failure becomes one ``BusError`` line saying what to do."""
    preflight(spec)
    try:
        bus, logged = _open_quietly(spec.interface, bus_keywords(spec))
    except _OpenFailed as failed:
        raise _open_error(spec, failed) from None
    for message in logged:
        print(f"hil: warning: python-can: {message}", file=sys.stderr)
    if spec.interface == "slcan" and str(spec.channel).startswith("socket://"):
        from hil.links.can.slcantcp import adopt

        adopt(bus)
    return bus
