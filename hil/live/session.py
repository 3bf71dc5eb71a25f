"""What joins the live server, the health channel and the status line to a run.

A run with a log serves the log's own messages: the recorder's writer, after writing each
message, hands its bytes and logTime to the session (``Recorder.tap``), which passes them to
the Foxglove server (queued per client, never waited for) and feeds the cycle records to
the health figures. So a live message is the MCAP's message byte for byte, each record is
shaped and encoded once, and the loop pays nothing more than for its log (the writer works
in the loop's idle time, ``hil.idle``).

A run without a log (``--no-log``, ``hil plant``): ``LiveSession.wrap(hooks)`` puts itself
behind the run's hooks; each appends the record to a bounded deque and returns, so the
loop pays an append. The publisher thread (``hil-live``), also only inside the loop's idle
time, shapes each record with the recorder's own code (fields with no value left out,
``t`` and ``wall_time``, events as ``foxglove.Log``, the same logTime), encodes it and hands
it to the server. A full deque drops the record (counted in ``/hil/health``'s
``live_dropped``).

Either way the publisher thread makes the health records (4 Hz; into the log as well) and
draws the status line. A server call that fails mid-run is a ``live_down`` event (and one
warning line); the run goes on and health still reaches the log.
"""

from __future__ import annotations

import collections
import contextlib
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Final

from hil.idle import Cost, IdleWindow
from hil.live.health import Health
from hil.live.server import LiveServer
from hil.live.status import StatusLine, status_text
from hil.log.encoding import encode_record
from hil.log.recorder import (
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_FAULT_TRUTH,
    TOPIC_FRAMES,
    TOPIC_HEALTH,
    TOPIC_MAVLINK,
    TOPIC_SUMMARY,
    Recorder,
)

HEALTH_PERIOD: Final = 0.25
"""s between two ``/hil/health`` records (4 Hz)."""
STATUS_PERIOD: Final = 1.0
POLL: Final = 0.01
"""s the publisher sleeps when its queue is empty: the most a live message waits."""
LINGER: Final = 0.3
"""s the server stays up after the summary, so that clients receive it."""


class _Shaper:
    """The recorder's record shaping and logTime, without a file: one source for both.

    ``Recorder._logged`` and ``Recorder._log_time`` read only these attributes.
    """

    _logged = Recorder._logged
    _log_time = Recorder._log_time

    def __init__(self, time_base: str, start_ns: int, ts: float | None):
        self.time_base = time_base
        self._start_ns = start_ns
        self._ts = ts if ts is not None and ts > 0 else None
        self._run_t = 0.0


class LiveSession:
    """A run's live publishing: ``wrap`` the hooks, ``start``, then ``finish(summary)`` or ``close``.

    ``server``: a started ``LiveServer`` or None (then only the status line, if any).
    ``recorder``: the run's log, if any: its time base is used, and health goes into it.
    ``status``: draw the status line (a real-time run on a terminal).
    """

    def __init__(
        self,
        server: LiveServer | None,
        node: str,
        *,
        time_base: str = "wall",
        ts: float | None = None,
        recorder: Recorder | None = None,
        status: StatusLine | None = None,
        total: int | None = None,
        queue_size: int = 65536,
    ):
        self.server = server
        self.recorder = recorder
        start_ns = recorder._start_ns if recorder is not None else time.time_ns()
        self._shape = _Shaper(recorder.time_base if recorder is not None else time_base, start_ns, ts)
        self.health = Health(node, ts)
        self.status = status if status is not None and status.enabled else None
        self.total = total
        self._queue: collections.deque = collections.deque()
        self._capacity = queue_size
        self.dropped = 0
        self.published = 0
        self.server_error: BaseException | None = None
        self._idle = IdleWindow()
        self._cost = Cost()  # of publishing one record
        self._health_cost = Cost()  # of a health record and the status line
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._finished = False
        # With a log, the log's writer publishes (see the module doc); without, this thread.
        self._from_log = recorder is not None
        if recorder is not None:
            recorder.tap = self._tap

    @property
    def active(self) -> bool:
        return self.server is not None or self.status is not None

    # --- the loop's side ---------------------------------------------------------------

    def _put(self, topic: str, rec: Any) -> None:
        if len(self._queue) < self._capacity:
            self._queue.append((topic, time.time_ns(), rec))
        else:
            self.dropped += 1

    def wrap(self, hooks: Mapping[str, Any]) -> dict[str, Any]:
        """The run's hooks with this session behind each (the recorder's are called first).

        A record without a wall clock stamp gets ``wall_time`` before either sees it, so the
        live and the logged record are equal.
        """
        out = dict(hooks)
        put = self._put
        if self._from_log:
            self._wrap_idle(hooks, out)
            return out  # the records reach the session through the log (Recorder.tap)

        def chain(name: str, topic: str | None, stamp: bool) -> None:
            inner = hooks.get(name)

            def hook(rec: dict[str, Any]) -> None:
                if stamp and "wall_time" not in rec:
                    rec["wall_time"] = time.time()
                if inner is not None:
                    inner(rec)
                put(topic or (TOPIC_MAVLINK if "msgid" in rec else TOPIC_FRAMES), rec)

            out[name] = hook

        chain("on_cycle", TOPIC_CYCLE, True)
        chain("on_event", TOPIC_EVENTS, True)
        chain("on_fault_truth", TOPIC_FAULT_TRUTH, True)
        chain("on_frame", None, False)  # a frame's wall clock is its own (the kernel's receive time)
        self._wrap_idle(hooks, out)
        return out

    def _wrap_idle(self, hooks: Mapping[str, Any], out: dict[str, Any]) -> None:
        """The loop's busy/idle times and its port: the health's and the idle window's."""
        inner_busy: Callable[..., None] | None = hooks.get("on_busy")
        idle = self._idle

        def on_busy(busy: bool, until: float | None = None) -> None:
            if inner_busy is not None:
                inner_busy(busy, until)
            idle.busy(busy, until)

        out["on_busy"] = on_busy
        inner_port = hooks.get("on_port")

        def on_port(port: Any) -> None:
            self.health.port = port
            if inner_port is not None:
                inner_port(port)

        out["on_port"] = on_port

    # --- the publisher thread ----------------------------------------------------------

    def start(self) -> None:
        if self._thread is None and self.active:
            self._thread = threading.Thread(target=self._run, name="hil-live", daemon=True)
            self._thread.start()

    def _publish(self, topic: str, wall_ns: int, rec: Any) -> None:
        shaped, log_time = self._shape._logged(topic, wall_ns, rec)
        self._serve(topic, shaped, None, log_time)

    def _tap(self, topic: str, rec: Any, data: bytes, log_time: int) -> None:
        """The log's writer thread, after each message it wrote (``Recorder.tap``)."""
        if topic != TOPIC_SUMMARY:  # the session publishes the summary itself (``finish``), before the log's
            self._serve(topic, rec, data, log_time)

    def _serve(self, topic: str, shaped: Any, data: bytes | None, log_time: int) -> None:
        """Health from a cycle record, and the message to the server (encoded here unless
        ``data`` is the log's bytes already)."""
        if topic == TOPIC_CYCLE:
            self.health.cycle(shaped)
        server = self.server
        if server is None or self.server_error is not None:
            return
        try:
            if data is None:
                data = encode_record(shaped, strict=topic != TOPIC_SUMMARY)
            server.log(topic, data, log_time)
            self.published += 1
        except Exception as exc:
            self._server_failed(exc)

    def _server_failed(self, exc: BaseException) -> None:
        self.server_error = exc
        message = f"live server failed ({exc}); the run goes on without it"
        with contextlib.suppress(Exception):
            print(f"hil: warning: {message}", file=sys.stderr, flush=True)
        if self.recorder is not None:
            self.recorder.event({"time": time.monotonic(), "kind": "live_down", "message": message,
                                 "wall_time": time.time()})  # fmt: skip
        with contextlib.suppress(Exception):
            self.server.stop()  # type: ignore[union-attr]

    def _health(self) -> dict[str, Any]:
        self.health.live_dropped = self.dropped
        h = self.health.record(time.time())
        if self.server is not None:
            if self.recorder is not None:
                self.recorder.health(h)  # served from the log (the tap)
            else:
                self._publish(TOPIC_HEALTH, time.time_ns(), h)
        return h

    def _publish_quietly(self, item: tuple[str, int, Any]) -> None:
        with contextlib.suppress(Exception):  # a record that does not shape: skip it, never stop
            self._publish(*item)

    def _health_and_status(self, show: bool) -> None:
        try:
            h = self._health()
        except Exception:
            return
        if show and self.status is not None:
            self.status.show(status_text(h, self.total, self._clients()))

    def _run(self) -> None:
        queue, idle = self._queue, self._idle
        due = {"health": time.monotonic() + HEALTH_PERIOD, "status": time.monotonic() + STATUS_PERIOD}
        while True:
            n = 0
            while queue:
                item = queue.popleft()
                idle.run(lambda item=item: self._publish_quietly(item), self._cost)
                n += 1
                if n % 32 == 0:
                    time.sleep(0)  # let the real-time thread have the interpreter
                    self._health_if_due(due)  # a queue that never empties must not starve health
            self._health_if_due(due)
            if self._stop.is_set() and not queue:
                return
            self._stop.wait(POLL)

    def _health_if_due(self, due: dict[str, float]) -> None:
        now = time.monotonic()
        if now < due["health"]:
            return
        due["health"] = max(due["health"] + HEALTH_PERIOD, now)
        show = now >= due["status"]
        if show:
            due["status"] = max(due["status"] + STATUS_PERIOD, now)
        self._idle.run(lambda: self._health_and_status(show), self._health_cost)

    def _clients(self) -> str:
        if self.server is None:
            return ""
        if self.server_error is not None:
            return "live: down"
        return f"live: {self.server.address.url}"

    # --- the end -----------------------------------------------------------------------

    def finish(self, summary: Mapping[str, Any] | None) -> None:
        """Publish the last health and ``summary`` on ``/hil/summary``, then stop. Idempotent."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
        thread, self._thread = self._thread, None
        self._stop.set()
        if thread is not None:
            thread.join(10.0)
        if self.status is not None:
            self.status.close()
        if self.server is not None and self.server_error is None:
            # With a log, health counts the cycles the log's writer has tapped: let it catch up
            # first, and serve that last health record (from the log) before the summary.
            if self._from_log and self.recorder is not None:
                self.recorder.drain()
            with contextlib.suppress(Exception):
                self._health()
            if self._from_log and self.recorder is not None:
                self.recorder.drain()
            if summary is not None:
                with contextlib.suppress(Exception):
                    self._publish(TOPIC_SUMMARY, time.time_ns(), dict(summary))
            time.sleep(LINGER)
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()

    def close(self) -> None:
        self.finish(None)
