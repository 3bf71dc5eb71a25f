"""python-can's slcan interface on a TCP socket (``slcan:socket://HOST:PORT``), made fit for a
lockstep loop: an SLCAN device on loopback (the C firmware's host program, QEMU's UART, an
outside ECU) answers within microseconds, and three habits of python-can and pyserial each
cost more than the device's whole step:

* pyserial's ``socket://`` leaves Nagle on: the second small write of a burst waits for the
  device's delayed ACK, ~40 ms (``TCP_NODELAY`` here);
* python-can reads an SLCAN line a byte at a time (``slcanBus._read``), each ``read(1)`` a
  ``select`` and a ``recv``, and a poll that finds nothing waits the port's 1 ms timeout: here the
  socket is read for everything it holds and whole lines are handed out;
* python-can writes each frame on its own (a ``send`` each, the device woken for each): frames
  sent inside ``batched(bus)`` go out in one write (a plant's FaultTruth and PlantState);

and pyserial's close sleeps 0.3 s "in case of quick reconnects", which here nobody makes.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from typing import Any

import can


class LinePort:
    """pyserial's ``socket://`` port under python-can's slcan: read a line at a time, writes held
    while batching; timeouts are the port's own."""

    def __init__(self, port: Any) -> None:
        object.__setattr__(self, "_port", port)
        object.__setattr__(self, "_buf", bytearray())
        object.__setattr__(self, "_held", None)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._port, name)

    def __setattr__(self, name: str, value: Any) -> None:  # write_timeout, set by python-can's send
        setattr(self._port, name, value)

    @property
    def in_waiting(self) -> int:
        return len(self._buf) or self._port.in_waiting  # the port's: 1 when its socket is readable

    def fill(self, timeout: float | None) -> bool:
        """What the socket holds, within ``timeout`` s (None: until something comes); False: nothing."""
        sock = self._port._socket
        if not select.select([sock], [], [], timeout)[0]:
            return False
        chunk = sock.recv(65536)
        if not chunk:
            import serial

            raise serial.SerialException("socket disconnected")  # what pyserial says
        self._buf += chunk
        return True

    def take_line(self) -> bytes | None:
        """The first line with its end (CR, or BEL for a refusal), or None when none is whole yet."""
        buf = self._buf
        ends = [i for i in (buf.find(b"\r"), buf.find(b"\a")) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = bytes(buf[:end])
        del buf[:end]
        return line

    def read(self, size: int = 1) -> bytes:
        if len(self._buf) < size and not self.fill(0):
            self._buf += self._port.read(size - len(self._buf))  # up to the port's timeout
        out = bytes(self._buf[:size])
        del self._buf[:size]
        return out

    def write(self, data: bytes) -> int:
        if self._held is not None:
            self._held.extend(data)
            return len(data)
        self.send_all(data)
        return len(data)

    def send_all(self, data: bytes) -> None:
        """``data`` on the socket: pyserial's write without its writability ``select`` after every
        send (python-can sets no write timeout, so pyserial waits on one each time); a full send
        buffer is waited for, up to the port's write timeout, with pyserial's errors."""
        import serial

        port = self._port
        sock = port._socket
        if sock is None:
            raise serial.PortNotOpenError()
        view = memoryview(data)
        while view:
            try:
                sent = sock.send(view)
            except BlockingIOError:  # the send buffer is full: wait for room below
                sent = 0
            except OSError as exc:
                raise serial.SerialException(f"write failed: {exc}") from exc
            view = view[sent:]
            if view and not select.select([], [sock], [], port._write_timeout)[0]:
                raise serial.SerialTimeoutException("Write timeout")

    def held(self) -> _Held:
        """Writes inside go out as one when it ends (nested: the outermost's end)."""
        return _Held(self)


    def reset_input_buffer(self) -> None:
        self._buf.clear()
        self._port.reset_input_buffer()

    def close(self) -> None:
        """pyserial's close without its 0.3 s sleep for a quick reconnect."""
        port = self._port
        sock = port._socket
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
            port._socket = None
        port.is_open = False


class _Held:
    """``LinePort.held()``: a plain context manager (a generator's costs a few us a state)."""

    __slots__ = ("_line", "_outer")

    def __init__(self, line: LinePort) -> None:
        self._line = line
        self._outer = False

    def __enter__(self) -> None:
        line = self._line
        if line._held is None:
            object.__setattr__(line, "_held", bytearray())
            self._outer = True

    def __exit__(self, *exc: object) -> None:
        if not self._outer:
            return
        line = self._line
        data = bytes(line._held)
        object.__setattr__(line, "_held", None)
        if data:
            try:
                line.send_all(data)
            except Exception as error:  # as python-can's own write words it
                raise can.CanOperationError("Could not write to serial device") from error


def _read_lines(bus: can.BusABC, port: LinePort) -> None:
    """python-can's slcan bus reading whole lines from ``port`` (``_read(timeout)``: a line, or
    None once ``timeout`` s passed without one), its errors as python-can words them."""

    def read_line(timeout: float | None) -> str | None:
        try:  # python-can's error_check, without a generator's context manager on every line
            line = port.take_line()  # the common case: the line is already here
            if line is not None:
                return line.decode()
            deadline = None if timeout is None else time.monotonic() + timeout
            while True:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                if not port.fill(left) and left is not None and time.monotonic() >= deadline:  # type: ignore[operator]
                    return None
                line = port.take_line()
                if line is not None:
                    return line.decode()
        except Exception as error:
            raise can.CanOperationError("Could not read from serial device") from error

    bus._read = read_line  # type: ignore[attr-defined]


def _no_delay(bus: can.BusABC) -> None:
    sock = getattr(getattr(bus, "serialPortOrig", None), "_socket", None)
    if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def adopt(bus: can.BusABC) -> None:
    """Fit python-can's slcan bus on a ``socket://`` channel as the module says."""
    _no_delay(bus)
    port = LinePort(bus.serialPortOrig)  # type: ignore[attr-defined]
    bus.serialPortOrig = port  # type: ignore[attr-defined]
    _read_lines(bus, port)


def batched(bus: can.BusABC) -> contextlib.AbstractContextManager[None]:
    """Frames sent on ``bus`` inside go out in one write where the bus is an adopted slcan socket;
    elsewhere each as it is sent."""
    port = getattr(bus, "serialPortOrig", None)
    return port.held() if isinstance(port, LinePort) else contextlib.nullcontext()
