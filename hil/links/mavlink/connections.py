"""MAVLink byte pipes: the endpoints of a pymavlink connection string, without pymavlink's parser.

pymavlink's ``mavutil.mavlink_connection`` picks MAVLink 1 or 2 from ``os.environ`` and its
``recv_match`` times out on the wall clock; hil needs neither. So an endpoint here only moves
bytes (``read``/``write``, a file descriptor for ``select``), and ``hil.links.mavlink.codec``
parses and packs them with the v20 dialect's own ``MAVLink`` object.

Endpoints, spelled as pymavlink's connection strings:

* ``udpin:HOST:PORT`` — listen on HOST:PORT; replies go to the one address the port is
  locked to (``Pipe.answer``; ``hil.links.mavlink.port.MavlinkPort`` picks it: the sender of
  the first packet that passed every check, moved only after that peer has been silent for
  the peer-lost time), not to whoever sent last as pymavlink's ``udpin`` does: another
  sender cannot steal the answers, whatever sysid it claims. Nothing can be sent before a
  packet was accepted;
* ``udpout:HOST:PORT`` — send to HOST:PORT; replies come back to the local port;
* ``tcp:HOST:PORT`` — connect (retried until the open timeout); ``tcpin:HOST:PORT`` — listen
  and take one client at a time (a connection is its own lock: no other client is read
  while it lasts);
* ``DEVICE[,BAUD]`` (``/dev/ttyUSB0,921600``, ``serial:/dev/ttyACM0:57600``) — a serial line,
  raw 8N1 at BAUD (default 57600).

Security default: an address other than loopback is refused unless the link is signed or the
user says ``--insecure`` (anyone on that network could then command the plant or feed the
controller states).
"""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
import termios
import time
from dataclasses import dataclass

from hil.errors import UserError

DEFAULT_BAUD = 57600
TCP_OPEN_TIMEOUT = 15.0  # s a tcp: endpoint keeps trying to connect
_BAUDS = {
    int(name[1:]): getattr(termios, name)
    for name in dir(termios)
    if name.startswith("B") and name[1:].isdigit()
}


class EndpointError(UserError):
    """A MAVLink endpoint that is malformed, not allowed, or cannot be opened."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # udpin, udpout, tcp, tcpin, serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        if self.kind == "serial":
            return True  # not on a network
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False  # a host name: it may resolve anywhere

    def counterpart(self) -> Endpoint:
        """The endpoint that talks to this one (``hil run`` gives it to the plant)."""
        other = {"udpin": "udpout", "udpout": "udpin", "tcpin": "tcp", "tcp": "tcpin"}.get(self.kind)
        if other is None:
            raise EndpointError(
                f"mavlink endpoint {self}: a serial line has no counterpart on this machine; "
                "run `hil plant` and `hil control` on the two ends instead of `hil run`"
            )
        return Endpoint(other, self.host, self.port)


def parse_endpoint(text: str) -> Endpoint:
    """An ``Endpoint`` from a pymavlink-style connection string; ``EndpointError`` naming it."""
    kind, sep, rest = text.partition(":")
    if sep and kind in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise EndpointError(
                f"mavlink endpoint {text!r}: expected {kind}:HOST:PORT, e.g. {kind}:127.0.0.1:14560"
            )
        return Endpoint("udpin" if kind == "udp" else kind, host.strip("[]"), int(port))
    device = rest if kind == "serial" and sep else text
    device, _, baud = (
        device.replace(":", ",", 1).partition(",") if kind == "serial" else device.partition(",")
    )
    if not device.startswith("/"):
        raise EndpointError(
            f"mavlink endpoint {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
            "tcpin:HOST:PORT or a serial device such as /dev/ttyUSB0,921600"
        )
    if baud and (not baud.isdigit() or int(baud) not in _BAUDS):
        raise EndpointError(f"mavlink endpoint {text!r}: unsupported baud rate {baud!r}")
    return Endpoint("serial", device=device, baud=int(baud) if baud else DEFAULT_BAUD)


def check_exposure(endpoint: Endpoint, signed: bool, insecure: bool) -> None:
    """Refuse a network address other than loopback on an unsigned link unless ``insecure``."""
    if endpoint.is_loopback or signed or insecure:
        return
    raise EndpointError(
        f"mavlink endpoint {endpoint}: not a loopback address and the link is not signed, so anyone "
        "on that network could send states or commands; set [mavlink] signing_key_file, or pass "
        "--insecure to allow it"
    )


class Pipe:
    """One open endpoint: bytes in and out, non-blocking, with a descriptor for ``select``."""

    def __init__(self, endpoint: Endpoint):
        self.endpoint = endpoint
        self._sock: socket.socket | None = None
        self._listen: socket.socket | None = None
        self._fd: int | None = None
        self._peer: tuple | None = None  # udp: where replies go
        self.source: tuple | None = None  # udp: the sender of the datagram ``read`` returned last
        try:
            self._open()
        except OSError as exc:
            raise EndpointError(f"mavlink endpoint {endpoint}: cannot open: {exc.strerror or exc}") from None

    def _open(self) -> None:
        ep = self.endpoint
        if ep.kind == "serial":
            fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            try:
                attrs = termios.tcgetattr(fd)
                # Raw 8N1: no echo, no line editing, no translation of CR/LF or flow control.
                attrs[0] = 0
                attrs[1] = 0
                attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
                attrs[3] = 0
                attrs[4] = attrs[5] = _BAUDS[ep.baud]
                attrs[6][termios.VMIN] = 0
                attrs[6][termios.VTIME] = 0
                termios.tcsetattr(fd, termios.TCSANOW, attrs)
            except termios.error as exc:
                os.close(fd)
                raise OSError(exc.args[0], f"not a serial line ({exc.args[-1]})") from None
            self._fd = fd
            return
        family = socket.AF_INET6 if ":" in ep.host else socket.AF_INET
        if ep.kind in ("udpin", "udpout"):
            sock = socket.socket(family, socket.SOCK_DGRAM)
            if ep.kind == "udpin":
                sock.bind((ep.host, ep.port))
            else:
                self._peer = socket.getaddrinfo(ep.host, ep.port, family, socket.SOCK_DGRAM)[0][4]
            sock.setblocking(False)
            self._sock = sock
        elif ep.kind == "tcpin":
            lsock = socket.socket(family, socket.SOCK_STREAM)
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.bind((ep.host, ep.port))
            lsock.listen(1)
            lsock.setblocking(False)
            self._listen = lsock
        else:  # tcp
            end = time.monotonic() + TCP_OPEN_TIMEOUT
            while True:
                try:
                    sock = socket.create_connection((ep.host, ep.port), timeout=2.0)
                    break
                except ConnectionRefusedError:
                    if time.monotonic() > end:
                        raise
                    time.sleep(0.2)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self._sock = sock

    def fileno(self) -> int:
        if self._fd is not None:
            return self._fd
        if self._sock is not None:
            return self._sock.fileno()
        assert self._listen is not None
        return self._listen.fileno()

    @property
    def can_send(self) -> bool:
        """False while a listening endpoint has no peer yet (udpin before the first datagram)."""
        if self.endpoint.kind in ("udpin",):
            return self._peer is not None
        return self._fd is not None or self._sock is not None

    def read(self) -> bytes:
        """What is there now (b"" when nothing is); never blocks."""
        if self._listen is not None and self._sock is None:
            try:
                sock, _ = self._listen.accept()
            except BlockingIOError:
                return b""
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self._sock = sock
        try:
            if self._fd is not None:
                return os.read(self._fd, 4096)
            assert self._sock is not None
            if self.endpoint.kind in ("udpin", "udpout"):
                data, self.source = self._sock.recvfrom(65535)
                return data
            data = self._sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionRefusedError:
            return b""  # udp: an ICMP port unreachable for an earlier send (the peer not up yet)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):  # EIO: a pty whose other end is closed
                return b""
            raise
        if not data and self.endpoint.kind in ("tcp", "tcpin"):
            self._drop_tcp()
        return data

    def answer(self, source: tuple | None) -> None:
        """udpin: send from now on to ``source`` (the peer address the port locked to)."""
        if self.endpoint.kind == "udpin" and source is not None:
            self._peer = source

    def _drop_tcp(self) -> None:
        """The tcp peer closed: a tcpin endpoint waits for the next client."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def write(self, data: bytes) -> bool:
        """Send ``data``; False when it could not go out (no peer yet, buffer full, peer gone)."""
        try:
            if self._fd is not None:
                return os.write(self._fd, data) == len(data)
            if self._sock is None:
                return False
            if self.endpoint.kind in ("udpin", "udpout"):
                if self._peer is None:
                    return False
                self._sock.sendto(data, self._peer)
                return True
            self._sock.sendall(data)
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return False
        except (BrokenPipeError, ConnectionResetError):
            self._drop_tcp()
            return False

    def wait_readable(self, timeout: float) -> bool:
        """Block up to ``timeout`` s (monotonic) for something to read."""
        import select

        readable, _, _ = select.select([self.fileno()], [], [], max(0.0, timeout))
        return bool(readable)

    def close(self) -> None:
        for s in (self._sock, self._listen):
            if s is not None:
                s.close()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._sock = self._listen = None
