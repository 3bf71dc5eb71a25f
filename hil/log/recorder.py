"""MCAP flight recorder: one file per run (or a set of them, ``hil.log.sets``), every frame,
cycle, fault sample and event.

Channels are JSON encoded with JSON-schema schemas, so Foxglove (and Lichtblick) open and
plot them without a plugin. Topics and the keys of their records (their schemas: ``hil.log.schemas``):

* ``/can/frames`` (``hil.CanFrame``): see ``CAN_FRAME_FIELDS``
* ``/mavlink/frames`` (``hil.MavlinkFrame``): see ``MAVLINK_FRAME_FIELDS`` (every MAVLink
  packet in and out, raw bytes as hex)
* ``/hil/cycle`` (``hil.Cycle``): see ``CYCLE_FIELDS``
* ``/hil/fault_truth`` (``hil.FaultTruth``): see ``FAULT_TRUTH_FIELDS``
* ``/hil/events`` (``foxglove.Log``, Foxglove's well-known schema, so its Log panel lists
  them): ``timestamp {sec, nsec}, level, message, name, file, line`` plus hil's own
  ``kind, t, mono_time, wall_time`` (the schema allows further fields)
* ``/hil/summary`` (``hil.Summary``): one free-form object, written by ``close``
* ``/hil/health`` (``hil.Health``): see ``HEALTH_FIELDS``; a few a second from ``hil.live``
  (runs with ``--live``), registered with its first record like ``/mavlink/frames``
* ``/hil/plant_step`` (``hil.PlantStep``): see ``PLANT_STEP_FIELDS``; one per plant step, in
  the plant's own log (``hil plant``), registered with its first record

Strict logs: every message is valid against its channel's JSON Schema (draft 2020-12,
as Foxglove's validator checks it). A field with no value is left out, never ``null``:
the schemas give one type string per field (Foxglove's parser takes no type arrays) and
``required`` lists only the fields every record has. JSON has no NaN or infinity
either (Foxglove's ``JSON.parse`` rejects the whole message), so a non-finite float is
left out too. Readers take ``rec.get(name)`` is None for all three.

One time base: every record carries ``t``, the run time (s) of the cycle it belongs to
(a cycle record its own; a frame, event or fault-truth sample the latest cycle's, before
the first cycle 0; a fault-truth sample its plant step's ``step * ts`` when ``ts`` is
known), and ``wall_time``, the wall clock (UNIX s) at the record. Monotonic stamps are
``mono_time`` (events, fault truth) and the cycle's ``deadline``/``wake``. The MCAP
logTime is the run's clock: in a real-time run (``time_base="wall"``) the wall clock at
the record, in a lockstep run or a simulation (``time_base="run"``) ``start + t``, with
``start`` the wall clock when the log was opened: Foxglove then plays the run at its own
speed however fast it was computed.

The real-time loop only appends ``(topic, time.time_ns(), t, record)`` to a bounded deque
(well under a microsecond); one writer thread builds the logged record, JSON-encodes,
writes, and ends the MCAP chunk at least every ``chunk_seconds``, flushing the file to
the OS each time, so a killed process loses at most the last chunk.
``hil.log.reader.read_log`` reads such an unfinished file back.
"""

from __future__ import annotations

import abc
import atexit
import collections
import contextlib
import math
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType

import hil
from hil.errors import UserError
from hil.idle import Cost, IdleWindow
from hil.log.encoding import encode_record
from hil.log.mcapwriter import FittedWriter, end_chunk
from hil.log.metadata import run_metadata
from hil.log.schemas import (
    CAN_FRAME_FIELDS,
    CONFIG_ATTACHMENT,
    CYCLE_FIELDS,
    DBC_ATTACHMENT,
    DEFAULT_EVENT_LEVEL,
    EVENT_FIELDS,
    EVENT_LEVELS,
    FAULT_TRUTH_FIELDS,
    FOXGLOVE_LOG_SCHEMA,
    HEALTH_FIELDS,
    LEGACY_SCHEMA_NAMES,
    MAVLINK_FRAME_FIELDS,
    PLANT_STEP_FIELDS,
    REQUIRED,
    SCHEMA_NAMES,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_FAULT_TRUTH,
    TOPIC_FRAMES,
    TOPIC_HEALTH,
    TOPIC_MAVLINK,
    TOPIC_PLANT_STEP,
    TOPIC_SUMMARY,
    TOPICS,
    schema_bytes,
    schema_of,
)
from hil.log.sets import AFTER_CYCLE, RUN_ID, SEGMENT, describe_files, segment_path
from hil.log.stats import CycleTimings

__all__ = [
    "CAN_FRAME_FIELDS",
    "CONFIG_ATTACHMENT",
    "CYCLE_FIELDS",
    "DBC_ATTACHMENT",
    "EVENT_FIELDS",
    "FAULT_TRUTH_FIELDS",
    "FOXGLOVE_LOG_SCHEMA",
    "HEALTH_FIELDS",
    "LEGACY_SCHEMA_NAMES",
    "MAVLINK_FRAME_FIELDS",
    "PLANT_STEP_FIELDS",
    "RENAMED",
    "REQUIRED",
    "SCHEMA_NAMES",
    "TIME_BASES",
    "TOPICS",
    "TOPIC_CYCLE",
    "TOPIC_EVENTS",
    "TOPIC_FAULT_TRUTH",
    "TOPIC_FRAMES",
    "TOPIC_HEALTH",
    "TOPIC_MAVLINK",
    "TOPIC_PLANT_STEP",
    "TOPIC_SUMMARY",
    "LogError",
    "Recorder",
    "run_metadata",
    "schema_of",
]


SWITCH_INTERVAL: Final = 0.0005
UNBOUNDED_CHUNK: Final = 1 << 40  # the MCAP writer's own chunk limit, never reached: _run ends chunks
MESSAGE_OVERHEAD: Final = 31  # bytes of an MCAP message record besides its data (chunk size count)
CHUNK_COST: Final = 1e-3  # s a chunk's end (zstd of up to chunk_size bytes) is first thought to take
FILE_COST: Final = 5e-3  # s a file's end and the next one's start are first thought to take
"""s: the longest the log writer thread keeps the interpreter from a control loop that waits."""


class LogError(UserError):
    """A log file cannot be written or read; the message is one line naming the file."""


_LAZY: Final = (TOPIC_MAVLINK, TOPIC_HEALTH, TOPIC_PLANT_STEP)  # registered with their first record, counted once used

TIME_BASES: Final = ("wall", "run")
"""``Recorder(time_base=...)``: logTime from the wall clock (real time) or ``start + t``."""

def _run_time(v: Any) -> float | None:
    """``v`` as a finite float (numpy scalars too), else None: a record's own ``t``."""
    if type(v) is float:  # the common case, first
        return v if math.isfinite(v) else None
    if v is None or isinstance(v, bool | str):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


RENAMED: Final = {
    TOPIC_FRAMES: {"timestamp": "wall_time"},
    TOPIC_MAVLINK: {"timestamp": "wall_time"},
    TOPIC_FAULT_TRUTH: {"timestamp": "mono_time"},
    TOPIC_EVENTS: {"time": "mono_time"},
}
"""Old field name -> current, per topic: what the links' hooks still call ``timestamp``
(CAN frames: the kernel's wall-clock receive time; fault truth: the monotonic arrival) or
``time`` (events: monotonic), and what logs written before strict logs hold. The
recorder writes, and ``hil.log.reader.read_log`` returns, the current names only."""

_EVENT_OWN: Final = frozenset(FOXGLOVE_LOG_SCHEMA["properties"])


# ---------------------------------------------------------------------------------------
# the recorder

_STOP: Final = object()
INLINE_BATCH: Final = 256  # records an inline recorder holds at most before it writes them


def _at_once(fn: Callable[[], Any], cost: Cost) -> Any:
    return fn()


class RecordSink(abc.ABC):
    """What a run hands its log: ``Recorder`` and ``hil.log.offload.OffloadedRecorder`` alike.
    Each record method passes ``(topic, record)`` to ``_put``; ``close(summary)`` ends the log."""

    @abc.abstractmethod
    def _put(self, topic: str, rec: Any) -> None:
        """Take one record of ``topic``: never block the loop for long, never raise."""

    @abc.abstractmethod
    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Write ``summary`` and finish the log; idempotent."""

    def frame(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/can/frames`` record (every frame seen or sent), or a ``/mavlink/frames``
        one (a record with a ``msgid``: the transport's port says which it is)."""
        self._put(TOPIC_MAVLINK if "msgid" in rec else TOPIC_FRAMES, rec)

    def cycle(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/hil/cycle`` record."""
        self._put(TOPIC_CYCLE, rec)

    def fault_truth(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/hil/fault_truth`` record."""
        self._put(TOPIC_FAULT_TRUTH, rec)

    def health(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/hil/health`` record (``hil.live``, a few a second)."""
        self._put(TOPIC_HEALTH, rec)

    def plant_step(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/hil/plant_step`` record (the plant's own log)."""
        self._put(TOPIC_PLANT_STEP, rec)

    def event(self, rec: Mapping[str, Any]) -> None:
        """Enqueue a ``/hil/events`` record."""
        self._put(TOPIC_EVENTS, rec)

    def _close_at_exit(self) -> None:
        with contextlib.suppress(Exception):
            self.close({"log_closed_at_exit": True})

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
            return
        # Do not let a log problem hide the exception that is already propagating.
        try:
            self.close({"log_aborted_by": f"{exc_type.__name__}: {exc}"})
        except LogError as log_exc:
            print(f"hil: WARNING: {log_exc}", file=sys.stderr, flush=True)


class Recorder(RecordSink):
    """Writes one MCAP log; ``frame``/``cycle``/``fault_truth``/``event`` never block or raise.

    ``Recorder(path, attachments={"config.toml": b"..."}, metadata=run_metadata({...}))``
    creates the parent directories and the file, writes the attachments and the metadata
    record ``"hil"`` at once (they survive a crash) and starts the writer thread.

    Records are plain dicts with the keys listed in the module doc; the writer encodes
    them later, so **do not mutate a dict after passing it**. When the queue holds
    ``queue_size`` records, new ones are dropped and counted in ``dropped`` and a warning
    goes to stderr (the first time, then at most once a second). Records passed after
    ``close`` are ignored.

    ``close(summary)`` drains the queue, writes ``summary`` plus ``log_dropped`` and
    ``log_counts`` (what the file holds) on ``/hil/summary`` and finishes the file.
    ``counts`` holds the number of records written per topic, over all files.

    ``split_cycles`` / ``split_bytes`` split the log (``hil.log.sets``): ``path`` is then the
    base of ``<base>-0001.mcap``, ``-0002``, ...; right after the cycle record numbered
    just below a multiple of ``split_cycles`` (or the first once the file has reached
    ``split_bytes``, give or take a chunk) the file is finished with its own summary
    (``log_segment``: run id, index, first and last cycle; ``log_segment_timing``: its
    cycles' counts and timing percentiles) and the next one is opened with
    the same attachments and metadata, so that every file is a whole log. ``paths``
    lists the files written.

    ``time_base`` (``TIME_BASES``): ``"wall"`` for a real-time run (logTime = wall clock at
    the record), ``"run"`` for lockstep runs and simulations (logTime = the wall clock at
    ``Recorder(...)`` + the record's run time ``t``), so that Foxglove's timeline is the
    run's. ``ts`` (the plant period, s) gives a fault-truth sample its step's time.

    ``inline``: no writer thread; the records are written in the caller's thread when its loop
    says it is idle (``loop_busy(False)``), or once ``INLINE_BATCH`` are queued, and at
    ``close``. For a loop with no deadline (lockstep, a simulation): a writer thread there
    only takes the interpreter lock from the loop at every wake (in a SIL lockstep run, 0.3 s
    of a 1.2 s loop), while the loop's own wait for its peer is the natural time to write.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        attachments: Mapping[str, bytes] | None = None,
        metadata: Mapping[str, str] | None = None,
        queue_size: int = 65536,
        chunk_seconds: float = 0.5,
        chunk_size: int = 64 * 1024,
        split_cycles: int | None = None,
        split_bytes: int | None = None,
        time_base: str = "wall",
        ts: float | None = None,
        inline: bool = False,
    ):
        if time_base not in TIME_BASES:
            raise ValueError(f"time_base must be one of {TIME_BASES}, not {time_base!r}")
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if not chunk_seconds > 0:
            raise ValueError("chunk_seconds must be > 0")
        if (split_cycles is not None and split_cycles < 1) or (split_bytes is not None and split_bytes < 1):
            raise ValueError("split_cycles and split_bytes must be >= 1")
        self.base = Path(path)
        self.time_base = time_base
        self._ts = ts if ts is not None and ts > 0 else None
        self._start_ns = time.time_ns()  # logTime of run time 0 (time_base "run")
        self._run_t = 0.0  # writer thread: run time of the latest cycle written
        self.dropped = 0
        self.counts: dict[str, int] = {t: 0 for t in TOPICS if t not in _LAZY}  # MAVLink, health: once used
        self.encode_errors = 0
        # Called by the writer with (topic, record as written, its bytes, logTime) after each
        # message: the live view (hil.live.session) serves the log's own bytes from here.
        self.tap: Callable[[str, Any, bytes, int], None] | None = None
        self._queue: collections.deque = collections.deque()
        self._capacity = queue_size
        self._chunk_seconds = chunk_seconds
        self._chunk_size = chunk_size
        self._poll = min(0.05, chunk_seconds / 5)
        # The writer works in the loop's idle time (hil.idle): each record, chunk end and
        # file end only when, as long as the longest of its kind lately took, it ends before
        # the loop wakes.
        self._window = IdleWindow()
        self._costs = {"record": Cost(), "chunk": Cost(CHUNK_COST), "file": Cost(FILE_COST)}
        self._chunk_bytes = 0  # bytes of messages in the chunk in progress (ended by _write_queued)
        self._chunk_started: float | None = None  # monotonic time of the chunk's first message
        self.inline = inline
        self._write_at = INLINE_BATCH if inline else math.inf
        self._inline_lock = threading.Lock()
        self._split_after: int | None = None  # the cycle after which the next file is due
        self._last_warning = -math.inf
        self._closed = False
        self._close_lock = threading.Lock()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._summary: dict[str, Any] | None = None
        self._attachments = {str(k): bytes(v) for k, v in (attachments or {}).items()}
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        # Splitting (hil.log.sets): after the cycle record that ends a segment, the next file.
        self._split_cycles, self._split_bytes = split_cycles, split_bytes
        self.split = split_cycles is not None or split_bytes is not None
        self.run_id = uuid.uuid4().hex[:16] if self.split else None
        self._next_boundary = split_cycles or 0  # first cycle number of the next segment
        self.paths: list[Path] = []
        self._file_counts: dict[str, int] = {}
        self._first_cycle: int | None = None
        self._last_cycle: int | None = None
        self._open(segment_path(self.base, 1) if self.split else self.base, after_cycle=-1)

        # The writer thread shares the interpreter lock with the control loop. A loop that
        # blocks in recv and wakes must get the lock back at once, not after the writer's
        # time slice (5 ms by default): with it, a node reading a flood recorded every frame
        # at one frame per slice, and its genuine frames queued behind the flood.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self._thread: threading.Thread | None = None
        if not inline:
            self._thread = threading.Thread(target=self._run, name=f"hil-recorder:{self.path.name}", daemon=True)
            self._thread.start()
        atexit.register(self._close_at_exit)

    @property
    def path(self) -> Path:
        """The file being written (the last one, once closed)."""
        return self.paths[-1]

    def describe(self) -> str:
        """Where the log went: the file, or the first and last of the set and how many."""
        return describe_files(self.paths)

    def _open(self, path: Path, after_cycle: int) -> None:
        """Create ``path`` with the attachments and the metadata (they survive a crash)."""
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fh = open(path, "wb")  # noqa: SIM115 - closed in _finish_file or _run
        except OSError as exc:
            raise LogError(f"cannot create log {path}: {exc.strerror or exc}") from None
        self.paths.append(path)
        self._fh = fh
        self._file_counts = dict.fromkeys(TOPICS, 0)
        self._first_cycle = self._last_cycle = None
        # This file's cycles, for its own summary when split; the next file reuses its memory.
        if hasattr(self, "_timings"):
            self._timings.reset()
        else:
            self._timings = CycleTimings()
        try:
            # Chunks are ended by _run on size or age, inside the loop's idle time: the
            # writer's own end on size would compress inside whichever add_message crossed it.
            self._writer = FittedWriter(fh, chunk_size=UNBOUNDED_CHUNK, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=f"hil/{hil.__version__}")
            self._channels: dict[str, int] = {}
            for topic in TOPICS:
                if topic not in _LAZY:  # registered with its first record: CAN logs stay as they were
                    self._register(topic)
            now = self._log_time(time.time_ns(), self._run_t)
            for name, data in self._attachments.items():
                try:
                    data.decode("utf-8")
                    media_type = "text/plain"
                except UnicodeDecodeError:
                    media_type = "application/octet-stream"
                self._writer.add_attachment(
                    create_time=now, log_time=now, name=name, media_type=media_type, data=data
                )
            meta = dict(self._metadata)
            if self.split:
                meta.update(
                    {RUN_ID: self.run_id, SEGMENT: str(len(self.paths)), AFTER_CYCLE: str(after_cycle)}
                )
            self._writer.add_metadata("hil", meta)
            fh.flush()
        except OSError as exc:
            with contextlib.suppress(OSError):  # closing flushes the buffer: fails the same way
                fh.close()
            raise LogError(f"cannot write log {path}: {exc.strerror or exc}") from None

    # --- hot path (caller's thread) ----------------------------------------------------

    def _put(self, topic: str, rec: Any) -> None:
        queue = self._queue
        if len(queue) < self._capacity:
            queue.append((topic, time.time_ns(), rec))
            if len(queue) >= self._write_at:  # inline: a batch is due whatever the loop says
                self._write_inline()
        else:
            self._overflow()

    def write_stamped(self, items: Iterable[tuple[str, int, Any]]) -> None:
        """Records stamped elsewhere, each ``(topic, time.time_ns() at the record, record)``: an
        ``OffloadedRecorder``'s (``hil.log.offload``), which this one writes in its child."""
        if self._closed:
            return
        self._queue.extend(items)
        if self._thread is None:
            self._write_inline()

    def _overflow(self) -> None:
        if self._closed:
            return
        self.dropped += 1
        now = time.monotonic()
        if now - self._last_warning >= 1.0:
            self._last_warning = now
            with contextlib.suppress(Exception):  # a warning must never break the caller's loop
                why = f"log writer failed ({self._error!r})" if self._error is not None else "log queue full"
                print(f"hil: WARNING: {why}, {self.dropped} records dropped", file=sys.stderr, flush=True)

    # --- writer thread -----------------------------------------------------------------

    def _register(self, topic: str) -> int:
        schema_id = self._writer.register_schema(
            name=SCHEMA_NAMES[topic], encoding=SchemaEncoding.JSONSchema, data=schema_bytes(topic)
        )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id
        )
        return self._channels[topic]

    def _log_time(self, wall_ns: int, t: float) -> int:
        """The MCAP logTime of a record: the run's clock (see the module doc)."""
        if self.time_base == "wall":
            return wall_ns
        return self._start_ns + max(0, round(t * 1e9))

    def _logged(self, topic: str, wall_ns: int, rec: Any) -> tuple[Any, int]:
        """The record as written, and its logTime: fields with no value left out, ``t`` and
        ``wall_time`` added, old field names renamed, an event as ``foxglove.Log``."""
        if topic == TOPIC_SUMMARY or not isinstance(rec, Mapping):
            return rec, self._log_time(wall_ns, self._run_t)
        renamed = RENAMED.get(topic)
        if renamed:
            out = {renamed.get(k, k): v for k, v in rec.items() if v is not None}
        else:
            out = {k: v for k, v in rec.items() if v is not None}
        t = _run_time(out.get("t"))
        if t is None:
            step = out.get("step")
            if topic == TOPIC_FAULT_TRUTH and self._ts is not None and isinstance(step, int):
                t = step * self._ts
            else:
                t = self._run_t
        elif topic in (TOPIC_CYCLE, TOPIC_PLANT_STEP):
            self._run_t = t
        out["t"] = t
        out.setdefault("wall_time", wall_ns / 1e9)
        log_time = self._log_time(wall_ns, t)
        if topic == TOPIC_EVENTS:
            kind = str(out.get("kind", ""))
            event = {
                "timestamp": {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000},
                "level": EVENT_LEVELS.get(kind, DEFAULT_EVENT_LEVEL),
                "message": str(out.get("message", "")),
                "name": kind,
                "file": "",
                "line": 0,
            }
            event.update((k, v) for k, v in out.items() if k not in _EVENT_OWN)
            out = event
        return out, log_time

    def _write(self, item: tuple[str, int, Any]) -> None:
        topic, wall_ns, rec = item
        try:
            rec, log_time = self._logged(topic, wall_ns, rec)
            data = encode_record(rec, strict=topic != TOPIC_SUMMARY)
        except Exception:
            self.encode_errors += 1
            return
        if topic not in self._channels:
            self._register(topic)
        self._writer.add_message(self._channels[topic], log_time=log_time, data=data, publish_time=log_time)
        self._chunk_bytes += len(data) + MESSAGE_OVERHEAD
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._file_counts[topic] += 1
        if topic == TOPIC_CYCLE:
            self._cycle_written(rec)
        tap = self.tap
        if tap is not None:
            try:
                tap(topic, rec, data, log_time)
            except Exception:  # whatever the tap does, the log goes on
                self.tap = None

    def _cycle_written(self, rec: Any) -> None:
        """Track the file's cycles; after the one that ends a segment, go on in the next file."""
        cycle = rec.get("cycle") if isinstance(rec, Mapping) else None
        if not isinstance(cycle, int):
            return
        if self._first_cycle is None:
            self._first_cycle = cycle
        self._last_cycle = cycle
        if not self.split:
            return
        self._timings.add(rec)
        due = False
        if self._split_cycles is not None and cycle + 1 >= self._next_boundary:
            self._next_boundary = ((cycle + 1) // self._split_cycles + 1) * self._split_cycles
            due = True
        if self._split_bytes is not None and self._fh.tell() >= self._split_bytes:
            due = True
        if due:
            self._split_after = cycle  # _run goes on in the next file, in an idle time of its own

    def _next_file(self) -> None:
        cycle, self._split_after = self._split_after, None
        self._finish_file({}, last=False)
        self._open(segment_path(self.base, len(self.paths) + 1), after_cycle=cycle)
        self._chunk_bytes = 0

    def _segment(self, last: bool) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "index": len(self.paths),
            "first_cycle": self._first_cycle,
            "last_cycle": self._last_cycle,
            "last": last,
        }

    def _finish_file(self, summary: Mapping[str, Any], last: bool) -> None:
        """Write the file's summary (``summary`` plus what the file holds) and finish it."""
        out = dict(summary)
        out["log_dropped"] = self.dropped
        # A run that did not use MAVLink has no /mavlink/frames count (logs from before it had none).
        unused = {TOPIC_SUMMARY} | {t for t in _LAZY if not self._file_counts[t]}
        out["log_counts"] = {t: n for t, n in self._file_counts.items() if t not in unused}
        if self.encode_errors:
            out["log_encode_errors"] = self.encode_errors
        if self.split:
            out["log_segment"] = self._segment(last)
            out["log_segment_timing"] = self._timings.summary()
        self._write((TOPIC_SUMMARY, time.time_ns(), out))
        self._writer.finish()
        self._fh.close()

    def drain(self, timeout: float = 5.0) -> bool:
        """Wait until every record passed so far is written (and tapped); False on timeout,
        after ``close`` or once the writer has failed. The live view's last health record
        counts the run's cycles from the log's tap, so it waits for the log first."""
        if self._closed or self._error is not None:
            return False
        written = threading.Event()
        self._queue.append(written)  # not counted against queue_size: one marker at a time
        if self._thread is None:
            self._write_inline()
        return written.wait(timeout)

    def loop_busy(self, busy: bool, until: float | None = None) -> None:
        """The control loop says it is inside a cycle (True) or idle (False) until ``until``
        (``time.monotonic()``; None: until a frame comes, as in lockstep).

        The writer thread then encodes and writes only inside the loop's idle time
        (``hil.idle``), so that it does not hold the interpreter lock when the loop wakes. An
        inline recorder writes what is queued now, when the loop goes idle, in its thread.
        """
        if self._thread is None:
            if not busy:
                self._write_inline()
            return
        self._window.busy(busy, until)

    def _end_chunk_now(self) -> None:
        end_chunk(self._writer)
        self._fh.flush()  # older mcap's fallback does not flush
        self._chunk_bytes = 0

    def _write_queued(self, run: Callable[[Callable[[], Any], Cost], Any], pause: bool) -> bool:
        """Write what is queued, each piece through ``run(fn, cost)`` (the thread's: inside the
        loop's idle window; inline: at once), ending chunks on size or age; ``pause``: leave the
        interpreter lock to the loop every few records. True once the stop marker is written."""
        queue, costs = self._queue, self._costs
        n = 0
        while queue:
            item = queue.popleft()
            if item is _STOP:
                self._finish()
                return True
            if isinstance(item, threading.Event):  # drain(): all before it is written
                item.set()
                continue
            run(lambda item=item: self._write(item), costs["record"])
            if self._split_after is not None:
                run(self._next_file, costs["file"])
                self._chunk_started = None
            if self._chunk_started is None:
                self._chunk_started = time.monotonic()
            n += 1
            if pause and n % 32 == 0:
                time.sleep(0)  # let the real-time thread have the GIL
            if self._chunk_bytes >= self._chunk_size or self._chunk_aged():
                run(self._end_chunk_now, costs["chunk"])
                self._chunk_started = None
        if self._chunk_aged():
            run(self._end_chunk_now, costs["chunk"])
            self._chunk_started = None
        return False

    def _chunk_aged(self) -> bool:
        started = self._chunk_started
        return started is not None and time.monotonic() - started >= self._chunk_seconds

    def _run(self) -> None:
        try:
            while not self._write_queued(self._window.run, pause=True):
                self._stop.wait(self._poll)
        except BaseException as exc:
            self._failed(exc)

    def _write_inline(self) -> None:
        """Inline: write what is queued in the caller's thread. A failure is the writer's, as
        in the thread: said once, the file stops there, the caller's loop goes on."""
        if self._error is not None:
            return
        with self._inline_lock:
            try:
                self._write_queued(_at_once, pause=False)
            except BaseException as exc:
                self._failed(exc)
                if not isinstance(exc, Exception):
                    raise

    def _failed(self, exc: BaseException) -> None:
        self._error = exc
        self._capacity = -1  # the hot path now drops (and warns) instead of queueing
        self._queue.clear()
        with contextlib.suppress(Exception):
            print(f"hil: WARNING: log writer failed, {self.path} stops here: {exc!r}", file=sys.stderr, flush=True)
        with contextlib.suppress(Exception):
            self._fh.close()

    def _finish(self) -> None:
        self._finish_file(self._summary or {}, last=True)

    # --- closing -----------------------------------------------------------------------

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Drain the queue, write the summary and finish the file. Idempotent.

        Raises ``LogError`` if the writer thread failed (e.g. disk full); the file then
        holds what was written before the failure and reads back as unfinished.
        """
        with self._close_lock:
            if self._closed:
                return
            self._summary = dict(summary or {})
            self._closed = True
            self._capacity = -1  # later records are ignored
            self._queue.append(_STOP)
            if self._thread is None:
                self._write_inline()
            else:
                self._stop.set()
                self._thread.join()
            atexit.unregister(self._close_at_exit)
        if self._error is not None:
            raise LogError(f"writing log {self.path} failed: {self._error}") from None

    @property
    def closed(self) -> bool:
        return self._closed
