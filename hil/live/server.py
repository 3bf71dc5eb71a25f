"""The Foxglove WebSocket server of ``--live``: its address, its channels, nothing writable."""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import socket
from dataclasses import dataclass
from typing import Any, Final

from hil.errors import UserError
from hil.live import DEFAULT_HOST
from hil.log.recorder import (
    SCHEMA_NAMES,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_FAULT_TRUTH,
    TOPIC_FRAMES,
    TOPIC_HEALTH,
    TOPIC_MAVLINK,
    TOPIC_PLANT_STEP,
    TOPIC_SUMMARY,
    schema_of,
)

SUBPROTOCOL: Final = "foxglove.sdk.v1"
"""What the Foxglove SDK's server speaks (a client must offer it: ``new WebSocket(url, [SUBPROTOCOL])``)."""
BACKLOG: Final = 4096
"""Messages the server buffers per client; beyond, a slow client loses its oldest data messages."""


def topics_for(mavlink: bool, plant: bool = False) -> tuple[str, ...]:
    """The channels a run publishes: the log's, with the frames of its transport, and health;
    a plant's run (``hil plant``) its steps too."""
    frames = TOPIC_MAVLINK if mavlink else TOPIC_FRAMES
    steps = (TOPIC_PLANT_STEP,) if plant else ()
    return (TOPIC_CYCLE, frames, TOPIC_FAULT_TRUTH, TOPIC_EVENTS, TOPIC_HEALTH, TOPIC_SUMMARY, *steps)


def schema_bytes(topic: str) -> bytes:
    """The topic's JSON Schema as the recorder writes it into the MCAP (compact)."""
    return json.dumps(schema_of(topic), separators=(",", ":")).encode()


@dataclass(frozen=True)
class Address:
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return all(ipaddress.ip_address(a[4][0]).is_loopback for a in socket.getaddrinfo(host, None))
        except (OSError, ValueError):
            return False


def parse_address(text: str) -> Address:
    """``PORT``, ``HOST:PORT`` or ``[V6]:PORT``; loopback unless a host is given."""
    text = text.strip()
    host, port_text = DEFAULT_HOST, text
    if text.startswith("["):
        end = text.find("]")
        if end < 0 or not text[end + 1 :].startswith(":"):
            raise UserError(f"--live {text}: expected [HOST]:PORT")
        host, port_text = text[1:end], text[end + 2 :]
    elif ":" in text:
        host, _, port_text = text.rpartition(":")
    if not host:
        raise UserError(f"--live {text}: empty host")
    try:
        port = int(port_text)
    except ValueError:
        raise UserError(f"--live {text}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise UserError(f"--live {text}: port {port} out of range 0-65535")
    return Address(host, port)


class LiveServer:
    """A started Foxglove server with one JSON channel per topic (``channels[topic]``).

    Read-only: no capabilities (no client publishing, parameters, services, playback), so
    a client can subscribe and nothing else. ``start`` raises ``UserError`` (one line) when
    the address cannot be bound.
    """

    def __init__(
        self, address: Address, topics: tuple[str, ...], name: str = "hil", loop_cpu: int | None = None
    ):
        self.address = address
        self.loop_cpu = loop_cpu
        self.topics = topics
        self.name = name
        self.channels: dict[str, Any] = {}
        self._server: Any = None
        self.threads: set[int] = set()  # the SDK's threads (Linux thread ids), once started
        self._context: Any = None
        self.port = address.port

    def start(self) -> None:
        before = _thread_ids()
        try:
            import foxglove
            from foxglove import Channel, Context, Schema
        except ImportError as exc:  # pragma: no cover - a dependency of hil
            raise UserError(f"--live: the foxglove-sdk package is missing ({exc})") from None
        ctx = self._context = Context()  # kept: a context that is collected closes its channels
        for topic in self.topics:
            schema = Schema(name=SCHEMA_NAMES[topic], encoding="jsonschema", data=schema_bytes(topic))
            self.channels[topic] = Channel(topic, schema=schema, message_encoding="json", context=ctx)
        try:
            self._server = foxglove.start_server(
                name=self.name,
                host=self.address.host,
                port=self.address.port,
                capabilities=[],
                context=ctx,
                message_backlog_size=BACKLOG,
            )
        except Exception as exc:  # the SDK says RuntimeError("FoxgloveError: Failed to bind port: ...")
            why = str(exc).removeprefix("FoxgloveError: ")
            raise UserError(f"--live {self.address}: cannot serve: {why}") from None
        self.port = self._server.port
        # The SDK's own threads (its Rust runtime) encode and send to the clients: at a lower
        # priority, a wake-up of the control loop never waits for them on a busy core; off the
        # CPU a --realtime loop is pinned to, they never share its caches or its core.
        # The runtime is one per process, started with the first server: later servers reuse
        # its threads, so they are remembered, and placed again for each server's loop.
        _SDK_THREADS.update(_thread_ids() - before)
        self.threads = _SDK_THREADS & _thread_ids()
        _lower_priority(self.threads)
        _place(self.threads, self.loop_cpu)

    def log(self, topic: str, data: bytes, log_time: int) -> None:
        self.channels[topic].log(data, log_time=log_time)

    def stop(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.stop()


SERVER_NICE: Final = 10


def _thread_ids() -> set[int]:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:  # not Linux: threads keep their priority
        return set()


_SDK_THREADS: set[int] = set()  # the Foxglove SDK runtime's threads in this process


def _place(tids: set[int], loop_cpu: int | None) -> None:
    """Every CPU this process may use but ``loop_cpu`` (all of them if None, or if that leaves none)."""
    allowed = os.sched_getaffinity(0)
    if loop_cpu is not None and len(allowed) > 1:
        allowed = allowed - {loop_cpu}
    for tid in tids:
        with contextlib.suppress(OSError):  # a thread that has ended
            os.sched_setaffinity(tid, allowed)


def _lower_priority(tids: set[int]) -> None:
    for tid in tids:
        with contextlib.suppress(OSError):  # a thread that has ended, or no permission
            os.setpriority(os.PRIO_PROCESS, tid, SERVER_NICE)  # Linux: per thread
