"""python-can's slcan interface on ``socket://`` as hil fits it (``hil.links.can.slcantcp``), against
a device on loopback: one write for a batch, no writability ``select`` after each send, no 0.3 s
reconnect sleep on close, and the errors python-can words."""

from __future__ import annotations

import contextlib
import socket
import threading

import can
import pytest
import serial
import serial.urlhandler.protocol_socket as pyserial_socket

import hil.links.can.slcantcp as slcantcp
from hil.links.can.bus import BusSpec, bus_keywords, open_bus
from hil.links.can.slcantcp import batched


class Device:
    """A TCP server that accepts one host and keeps what it reads, segment by segment."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.accepted = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        self.conn, _ = self.listener.accept()
        self.accepted.set()

    def read_exactly(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.conn.recv(n - len(out))  # type: ignore[union-attr]
            assert chunk, "the host closed the connection"
            out += chunk
        return out

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listener.close()


class CountingSocket:
    """The port's socket, its sends counted."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.sends = sock, 0

    def send(self, data) -> int:
        self.sends += 1
        return self.sock.send(data)

    def __getattr__(self, name):
        return getattr(self.sock, name)


@pytest.fixture
def link():
    dev = Device()
    bus = open_bus(BusSpec("slcan", f"socket://127.0.0.1:{dev.port}"))
    assert dev.accepted.wait(5)
    dev.conn.settimeout(10)  # type: ignore[union-attr]
    yield dev, bus
    with contextlib.suppress(can.CanError):  # a test that closed it already
        bus.shutdown()
    dev.close()


def msg(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def line(can_id: int, data: bytes) -> bytes:
    return f"t{can_id:03X}{len(data)}{data.hex().upper()}\r".encode()


def counted(bus) -> CountingSocket:
    port = bus.serialPortOrig._port
    counting = CountingSocket(port._socket)
    port._socket = counting
    return counting


def skip_opening(dev: Device, bus) -> None:
    """Everything python-can wrote on opening, up to a marker frame."""
    bus.send(msg(0x7FF, b"\x00"))
    seen = b""
    while not seen.endswith(line(0x7FF, b"\x00")):
        seen += dev.conn.recv(4096)  # type: ignore[union-attr]


def test_two_frames_sent_in_a_batch_go_out_in_one_send_and_unbatched_in_one_each(link, monkeypatch):
    dev, bus = link
    skip_opening(dev, bus)
    sock = counted(bus)
    a, b = msg(0x120, bytes(range(8))), msg(0x121, bytes(range(8, 16)))
    with batched(bus):
        bus.send(a)
        bus.send(b)
        assert sock.sends == 0  # held until the batch ends
    assert sock.sends == 1
    assert dev.read_exactly(2 * len(line(0x120, bytes(8)))) == line(0x120, bytes(range(8))) + line(
        0x121, bytes(range(8, 16))
    )
    bus.send(a)
    bus.send(b)
    assert sock.sends == 3


def test_a_send_waits_on_no_select_and_never_goes_through_pyserials_write(link, monkeypatch):
    dev, bus = link
    skip_opening(dev, bus)
    selects = []
    real_select = slcantcp.select.select
    monkeypatch.setattr(slcantcp.select, "select", lambda *a: selects.append(a) or real_select(*a))

    def refused(self, data):
        raise AssertionError("pyserial's write used")

    monkeypatch.setattr(pyserial_socket.Serial, "write", refused)
    for i in range(5):
        bus.send(msg(0x120, bytes([i] * 8)))
    assert selects == []
    assert dev.read_exactly(5 * 22) == b"".join(line(0x120, bytes([i] * 8)) for i in range(5))


def test_closing_the_socket_makes_no_reconnect_sleep_and_the_device_sees_the_end(link, monkeypatch):
    dev, bus = link
    skip_opening(dev, bus)
    sleeps = []
    monkeypatch.setattr(pyserial_socket.time, "sleep", sleeps.append)
    bus.shutdown()
    assert sleeps == []  # pyserial's close sleeps 0.3 s "in case of quick reconnects"
    rest = b""
    while chunk := dev.conn.recv(4096):  # type: ignore[union-attr]
        rest += chunk
    assert rest == b"C\r"  # python-can's last word ("close the channel"), then the end of the stream


def test_a_line_that_is_not_text_is_a_can_operation_error_as_python_can_words_it(link):
    dev, bus = link
    dev.conn.sendall(b"t12\xff\xfe\r")  # type: ignore[union-attr]
    with pytest.raises(can.CanOperationError, match="Could not read from serial device"):
        bus.recv(2.0)
    dev.conn.sendall(line(0x121, b"\x01\x02"))  # type: ignore[union-attr]
    got = bus.recv(2.0)  # the next line is read as ever
    assert got.arbitration_id == 0x121 and bytes(got.data) == b"\x01\x02"


def test_a_device_that_stops_reading_fails_the_write_after_the_ports_write_timeout(link):
    dev, bus = link
    skip_opening(dev, bus)
    port = bus.serialPortOrig
    port.write_timeout = 0.2
    with pytest.raises(serial.SerialTimeoutException, match="Write timeout"):
        port.write(b"x" * (64 << 20))  # more than loopback's buffers hold: the device reads nothing


def test_an_slcan_socket_opens_without_python_cans_serial_reset_wait_unless_configured():
    assert bus_keywords(BusSpec("slcan", "socket://127.0.0.1:5000"))["sleep_after_open"] == 0
    given = BusSpec("slcan", "socket://127.0.0.1:5000", origin="hil.toml", settings={"sleep_after_open": 0.5})
    assert bus_keywords(given)["sleep_after_open"] == 0.5
    assert "sleep_after_open" not in bus_keywords(BusSpec("slcan", "/dev/ttyACM0"))  # a serial adapter may need it
