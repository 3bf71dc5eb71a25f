"""The log written by a process of its own: ``OffloadedRecorder`` is a ``Recorder`` whose records
are encoded and written in a child process, on the other core.

For a loop with no deadline that is bound by its own interpreter (SIL in lockstep: the C firmware
answers in microseconds, the plant's Python is the whole step), the writer's work in the loop's
process, thread or inline, is a quarter of the loop whatever its timing: a frame record costs
10-25 us to shape, encode and add to the MCAP chunk, four records a step. Here the loop only
collects the records and every ``BATCH`` of them hands them over in one pickle on a pipe (a few
us a step); the child writes them with an inline ``Recorder``: the same code, the same messages.

Nothing is dropped: the pipe is the queue (1 MiB), and a child that falls behind makes the loop
wait on the write. The file's own errors (cannot create it, a disk full) come back as
``LogError`` naming it: creating it is checked here at once, writing at ``close``. The child is
in a session of its own and ignores SIGINT (the run's process stops the run and closes the log);
it ends when its pipe ends: a parent killed outright still leaves a finished file, its summary
saying so.

Not for a live view (``tap``): its publisher reads the log's bytes in the loop's process.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import json
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import hil
from hil.log.encoding import encode_record
from hil.log.recorder import LogError, Recorder, RecordSink
from hil.log.sets import describe_files, segment_path

BATCH: Final = 256  # records collected at most before they go to the writer, idle or not
PIPE_SIZE: Final = 1 << 20  # bytes the pipe holds: ~1800 SIL steps, a child's start-up and then some
CLOSE_TIMEOUT: Final = 120.0  # s the child may take to write what is left and finish the file
_HEADER: Final = struct.Struct("<cI")  # tag, length of what follows
_ARGS, _RECORDS, _CLOSE = b"a", b"r", b"c"
_HIL_ROOT: Final = str(Path(hil.__file__).resolve().parent.parent)  # the child imports this very hil


def _picklable(item: tuple[str, int, Any]) -> tuple[str, int, Any]:
    """A record pickle refuses (an object of the run's own), made of what its JSON would say."""
    topic, stamp, rec = item
    try:
        pickle.dumps(rec)
        return item
    except Exception:
        return topic, stamp, json.loads(encode_record(rec, strict=False))


def _blob(tag: bytes, data: bytes) -> bytes:
    return _HEADER.pack(tag, len(data)) + data


class OffloadedRecorder(RecordSink):
    """``Recorder``'s interface (``frame``, ``cycle``, ... ``event``, ``loop_busy``, ``drain``,
    ``close``, ``describe``, ``paths``, ``counts``, ``dropped``) with the writing in a child
    process; the arguments are ``Recorder``'s."""

    def __init__(
        self,
        path: str | Path,
        *,
        attachments: Mapping[str, bytes] | None = None,
        metadata: Mapping[str, str] | None = None,
        split_cycles: int | None = None,
        split_bytes: int | None = None,
        time_base: str = "wall",
        ts: float | None = None,
    ):
        self.base = Path(path)
        self.split = split_cycles is not None or split_bytes is not None
        first = segment_path(self.base, 1) if self.split else self.base
        try:  # the error now, naming the file, as Recorder's: the child creates it again
            first.parent.mkdir(parents=True, exist_ok=True)
            first.open("wb").close()
        except OSError as exc:
            raise LogError(f"cannot create log {first}: {exc.strerror or exc}") from None
        self.paths: list[Path] = [first]
        self.time_base = time_base
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.encode_errors = 0
        # A deque: a record appended from another thread while a batch goes is in this one or the next.
        self._batch: collections.deque[tuple[str, int, Any]] = collections.deque()
        self._closed = False
        self._error: str | None = None
        self._close_lock = threading.Lock()
        self._send_lock = threading.Lock()  # the loop's thread, and an event from another
        args = {
            "path": str(path), "attachments": dict(attachments or {}), "metadata": dict(metadata or {}),
            "split_cycles": split_cycles, "split_bytes": split_bytes, "time_base": time_base, "ts": ts,
        }  # fmt: skip
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "hil.log.offload"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,  # a Ctrl-C is the run's to handle: it closes the log
            env={**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (_HIL_ROOT, os.environ.get("PYTHONPATH"))))},
        )
        self._fd = self._proc.stdin.fileno()  # type: ignore[union-attr]
        with contextlib.suppress(ImportError, OSError):  # Linux: a deeper queue than the default 64 KiB
            import fcntl

            fcntl.fcntl(self._fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_SIZE)
        self._send(_blob(_ARGS, pickle.dumps(args)))
        atexit.register(self._close_at_exit)

    # --- the loop's side --------------------------------------------------------------

    def _put(self, topic: str, rec: Any) -> None:
        if self._closed:
            return
        self._batch.append((topic, time.time_ns(), rec))
        if len(self._batch) >= BATCH:
            self._flush()

    def loop_busy(self, busy: bool, until: float | None = None) -> None:
        """Nothing to do: a batch goes when it is full. Handing over each step's four records
        when the loop waits woke the writer 3000 times a SIL run, and the wake-ups (the child's
        and then the loop's, descheduled by it) cost the loop more than the writing had."""

    def drain(self, timeout: float = 5.0) -> bool:
        """What was collected goes to the writer (written by the time ``close`` returns)."""
        if self._closed or self._error is not None:
            return False
        self._flush()
        return self._error is None

    @property
    def tap(self) -> None:
        return None  # the bytes are written in the child: no live view here

    def _flush(self) -> None:
        queue = self._batch
        batch = [queue.popleft() for _ in range(len(queue))]
        if not batch:
            return
        try:  # pickle, not marshal: marshal writes a numpy value as its raw bytes, silently
            blob = _blob(_RECORDS, pickle.dumps(batch, pickle.HIGHEST_PROTOCOL))
        except Exception:  # unpicklable: each record as the writer would write it
            blob = _blob(_RECORDS, pickle.dumps([_picklable(item) for item in batch], pickle.HIGHEST_PROTOCOL))
        if not self._send(blob):
            self.dropped += len(batch)

    def _send(self, blob: bytes) -> bool:
        if self._error is not None:
            return False
        view = memoryview(blob)
        try:
            with self._send_lock:
                while view:
                    view = view[os.write(self._fd, view) :]
        except OSError as exc:  # the child is gone: its exit status says why at close
            self._error = f"log writer process ended ({exc.strerror or exc})"
            print(f"hil: WARNING: {self._error}, {self.base} stops here", file=sys.stderr, flush=True)
            return False
        return True

    # --- closing ----------------------------------------------------------------------

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Hand over what is left and the summary, wait for the child to finish the file."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True  # what comes later is ignored, as by Recorder
            self._flush()
            self._send(_blob(_CLOSE, pickle.dumps(dict(summary or {}))))
            proc = self._proc
            try:  # the end of its pipe, then its result on stdout as it exits
                out, _ = proc.communicate(timeout=CLOSE_TIMEOUT)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
                out = b""
            atexit.unregister(self._close_at_exit)
        result = pickle.loads(out) if out else None
        if result is None:
            raise LogError(f"writing log {self.base} failed: the writer process exited {proc.returncode}")
        self.paths = [Path(p) for p in result["paths"]]
        self.counts, self.encode_errors = result["counts"], self.encode_errors + result["encode_errors"]
        self.dropped += result["dropped"]
        if result["error"] is not None:
            raise LogError(result["error"])
        if self._error is not None:
            raise LogError(f"writing log {self.base} failed: {self._error}")

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def path(self) -> Path:
        return self.paths[-1]

    def describe(self) -> str:
        return describe_files(self.paths)


# --- the child ----------------------------------------------------------------------------


def _read_exactly(stream: Any, n: int) -> bytes | None:
    data = stream.read(n)
    return data if len(data) == n else None


def _serve(stdin: Any, stdout: Any) -> int:
    """Write the records coming on ``stdin`` with an inline ``Recorder``; its result on ``stdout``."""
    header = _read_exactly(stdin, _HEADER.size)
    if header is None:
        return 2
    tag, n = _HEADER.unpack(header)
    args = pickle.loads(stdin.read(n))
    try:
        rec = Recorder(args.pop("path"), inline=True, **args)
    except LogError as exc:
        stdout.write(pickle.dumps({"paths": [], "counts": {}, "encode_errors": 0, "dropped": 0, "error": str(exc)}))
        return 1
    summary: dict[str, Any] = {"log_closed_at_exit": True, "log_writer": "the run ended without closing its log"}
    while (header := _read_exactly(stdin, _HEADER.size)) is not None:
        tag, n = _HEADER.unpack(header)
        data = _read_exactly(stdin, n)
        if data is None:
            break
        if tag == _CLOSE:
            summary = pickle.loads(data)
            break
        rec.write_stamped(pickle.loads(data))
    error = None
    try:
        rec.close(summary)
    except LogError as exc:
        error = str(exc)
    result = {"paths": [str(p) for p in rec.paths], "counts": rec.counts, "encode_errors": rec.encode_errors,
              "dropped": rec.dropped, "error": error}  # fmt: skip
    stdout.write(pickle.dumps(result))
    stdout.flush()
    return 0 if error is None else 1


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run's process stops the run and closes the log
    # Only idle time: a writer that preempted the firmware or the loop (the firmware woken on the
    # loop's core) cost the loop more than it saved; a full pipe stops the loop, which frees a core.
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    return _serve(sys.stdin.buffer, sys.stdout.buffer)


if __name__ == "__main__":
    sys.exit(main())
