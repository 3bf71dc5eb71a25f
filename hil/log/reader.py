"""Reading a recorder log back, including one whose writer was killed.

The file is read front to back with mcap's streaming reader, chunk by chunk (each chunk
CRC-checked), so an unfinished file (no summary section, no footer, maybe a torn last
chunk) yields everything up to the damage plus a warning saying where reading stopped.
Only files that are missing, not MCAP, or too short to hold anything are errors.

Records come back as written: a field with no value is absent (``rec.get(name)`` is None),
as in older logs it was null. Older logs' field names are renamed to the current ones
(``hil.log.recorder.RENAMED``: a frame's ``timestamp`` is its ``wall_time``, an event's
``time`` its ``mono_time``) and their ``hil.Event`` events are read like ``foxglove.Log`` ones.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from collections import Counter
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import orjson
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from hil.log.chunks import read_chunk
from hil.log.recorder import (
    CYCLE_FIELDS,
    LEGACY_SCHEMA_NAMES,
    RENAMED,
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
    LogError,
)
from hil.trace import Trace

__all__ = [
    "LogContents", "LogError", "check_cycles", "cycles_to_trace", "plant_cycles", "read_log", "read_metadata",
]  # fmt: skip

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class LogContents:
    """Everything read from one log. ``complete`` is False when the file has no footer."""

    path: str
    cycles: list[dict] = field(default_factory=list)
    frames: list[dict] = field(default_factory=list)
    mavlink: list[dict] = field(default_factory=list)  # /mavlink/frames
    fault_truth: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    health: list[dict] = field(default_factory=list)  # /hil/health (runs with --live)
    plant_steps: list[dict] = field(default_factory=list)  # /hil/plant_step (a plant's log)
    summary: dict | None = None
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    warning: str | None = None
    """All problems in one line ("; "-separated), None for a clean, complete file."""
    warnings: list[str] = field(default_factory=list)
    """The same problems one by one: where reading stopped, skipped topics/schemas."""


_LISTS = {
    TOPIC_CYCLE: "cycles",
    TOPIC_FRAMES: "frames",
    TOPIC_MAVLINK: "mavlink",
    TOPIC_FAULT_TRUTH: "fault_truth",
    TOPIC_EVENTS: "events",
    TOPIC_HEALTH: "health",
    TOPIC_PLANT_STEP: "plant_steps",
}


class _BoundedReader:
    """File wrapper whose reads never ask for more than what is left of the file.

    A damaged length field (a string or data length inside a record) would otherwise make
    the reader allocate up to 4 GiB or 16 EiB before finding out the file is shorter.
    """

    def __init__(self, fh: Any, size: int):
        self._fh = fh
        self._size = size

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._fh.tell()
        return self._fh.read(left if n < 0 else max(0, min(n, left)))

    def tell(self) -> int:
        return self._fh.tell()


#: A chunk claiming to inflate to more than this is treated as damaged.
MAX_CHUNK_BYTES = 1 << 30


def _describe(exc: BaseException) -> str:
    if isinstance(exc, CRCValidationError):
        return "chunk fails its CRC check"
    if isinstance(exc, RecordLengthLimitExceeded):
        return f"implausible record length ({exc})"
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def read_log(path: str | Path, topics: Collection[str] | None = None) -> LogContents:
    """Read a recorder log; tolerate an unfinished or damaged tail (see ``LogContents``).

    With ``topics``, messages of other topics are not decoded (attachments and metadata
    are always read): a replay needs only the cycles and reads several times faster.

    Raises ``LogError`` (one line) if the file is missing, unreadable, not MCAP, or too
    short or damaged to hold even the MCAP header.
    """
    path = Path(path)
    _check_head(path)
    try:
        size = path.stat().st_size
        fh = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogError(f"log {path}: cannot open: {exc.strerror or exc}") from None
    with fh:
        return _read_stream(fh, path, size, topics)


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``hil`` metadata of a log, read from its head only (the recorder writes it before any
    chunk): what ``hil.log.sets`` needs to put the files of a split log in order."""
    path = Path(path)
    _check_head(path)
    meta: dict[str, str] = {}
    with open(path, "rb") as fh:
        reader = StreamReader(_BoundedReader(fh, path.stat().st_size), emit_chunks=True, validate_crcs=False)
        try:
            for record in reader.records:
                if isinstance(record, Metadata) and record.name == "hil":
                    meta.update(record.metadata)
                elif isinstance(record, Chunk | Message | DataEnd | Footer):
                    break
        except Exception:  # a damaged head: read_log says what is wrong, later
            pass
    return meta


def _check_head(path: Path) -> None:
    """Raise ``LogError`` unless ``path`` is a readable file starting like an MCAP file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise LogError(f"log {path}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"log {path}: is a directory, not a log file") from None
    except OSError as exc:
        raise LogError(f"log {path}: cannot open: {exc.strerror or exc}") from None
    if size == 0:
        raise LogError(f"log {path}: file is empty")
    if head != MCAP_MAGIC[: len(head)]:
        raise LogError(f"log {path}: not an MCAP file (bad magic {head[:8]!r})")
    if len(head) < len(MCAP_MAGIC):
        raise LogError(f"log {path}: too short to be an MCAP file ({size} bytes)")


class _Reader(StreamReader):
    """mcap's stream reader, skipping the index records (message, chunk, attachment and
    metadata indexes, statistics, summary offsets): hil reads a log front to back and needs
    none of them, and a message index is one small read per message of its chunk, most of a
    log's reading time after the chunks. ``_read_record`` is mcap 1.x's (pinned below 2)."""

    _SKIPPED = frozenset(
        {
            Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
            Opcode.STATISTICS, Opcode.SUMMARY_OFFSET,
        }
    )  # fmt: skip

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode in self._SKIPPED:
            self._stream.read(length)
            return _SKIPPED  # yielded (None is not), so that the caller's count of good bytes moves on
        return super()._read_record(opcode, length)


_SKIPPED: Final = object()  # an index record, read over


def _loads(data: bytes) -> Any:
    """A message's JSON, exactly as the standard library reads it: by orjson (native, several
    times faster), except what orjson refuses (NaN, Infinity) and a number token of 20 digits
    or more (after ``:``, ``[``, ``,``, a space or a sign), which may be an integer beyond 64
    bits, which orjson would make a float."""
    if _LONG_DIGITS.search(data) is None:
        with contextlib.suppress(orjson.JSONDecodeError):
            return orjson.loads(data)
    return json.loads(data)


_LONG_DIGITS = re.compile(rb"[:\[,\s-][0-9]{20}")


def _read_stream(fh: Any, path: Path, size: int, topics: Collection[str] | None = None) -> LogContents:
    out = LogContents(path=str(path))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    skipped_topics: Counter[str] = Counter()
    skipped_schema: Counter[tuple[str, str]] = Counter()
    skipped_encoding: Counter[tuple[str, str]] = Counter()
    undecodable: Counter[str] = Counter()
    unknown_channel = 0
    header_seen = footer_seen = data_end_seen = False
    good = len(MCAP_MAGIC)  # end of the last record read completely
    stop_reason: str | None = None

    def on_message(channel_id: int, data: bytes) -> None:
        nonlocal unknown_channel
        channel = channels.get(channel_id)
        if channel is None:
            unknown_channel += 1
            return
        topic = channel.topic
        if topics is not None and topic not in topics:
            return
        expected = SCHEMA_NAMES.get(topic)
        if expected is None:
            skipped_topics[topic] += 1
            return
        schema = schemas.get(channel.schema_id)
        name = schema.name if schema is not None else "<none>"
        if name != expected and name != LEGACY_SCHEMA_NAMES.get(topic):
            skipped_schema[(topic, name)] += 1
            return
        if channel.message_encoding != "json":
            skipped_encoding[(topic, channel.message_encoding)] += 1
            return
        try:
            rec = _loads(data)
        except (ValueError, UnicodeDecodeError):
            undecodable[topic] += 1
            return
        if not isinstance(rec, dict):
            undecodable[topic] += 1
            return
        if topic == TOPIC_SUMMARY:
            out.summary = rec
            return
        renamed = RENAMED.get(topic)
        if renamed is not None and not renamed.keys().isdisjoint(rec):  # a log from before strict logs
            rec = {renamed.get(k, k): v for k, v in rec.items()}
            if topic == TOPIC_EVENTS and "name" not in rec:
                rec["name"] = rec.get("kind")
        getattr(out, _LISTS[topic]).append(rec)

    def on_schema(schema: Schema) -> None:
        schemas[schema.id] = schema

    def on_channel(channel: Channel) -> None:
        channels[channel.id] = channel

    def on_record(record: Any) -> None:
        if isinstance(record, Message):
            on_message(record.channel_id, record.data)
        elif isinstance(record, Schema):
            on_schema(record)
        elif isinstance(record, Channel):
            on_channel(record)

    fh = _BoundedReader(fh, size)
    reader = _Reader(fh, emit_chunks=True, validate_crcs=False, record_size_limit=max(size, 1))
    records = reader.records
    cut_off = f"the record at byte {{good}} is cut off at the end of the file ({size} bytes)"
    unfinished = False  # stopped because the file simply ends (writer killed), not damage
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except EndOfFile:
            unfinished = True
            if footer_seen:
                stop_reason = "the footer is not followed by the closing MCAP magic"
            elif good >= size:
                stop_reason = "the file ends after the last complete record, without summary or footer"
            else:
                stop_reason = cut_off.format(good=good)
            break
        except Exception as exc:
            if fh.tell() >= size:
                unfinished = True
                stop_reason = cut_off.format(good=good)
            else:
                stop_reason = f"damaged record at byte {good}: {_describe(exc)}"
            break
        if isinstance(record, Chunk):
            # Decode the whole chunk before using any of it: a damaged chunk adds nothing.
            try:
                if record.uncompressed_size > MAX_CHUNK_BYTES:
                    raise ValueError(f"implausible uncompressed size {record.uncompressed_size}")
                read_chunk(record, on_message, on_schema, on_channel)
            except Exception as exc:
                stop_reason = f"chunk at byte {good} is damaged: {_describe(exc)}"
                break
        elif isinstance(record, Header):
            header_seen = True
        elif isinstance(record, Attachment):
            out.attachments[record.name] = bytes(record.data)
        elif isinstance(record, Metadata):
            if record.name == "hil":
                out.metadata.update(record.metadata)
            else:
                out.metadata.update({f"{record.name}.{k}": v for k, v in record.metadata.items()})
        elif isinstance(record, DataEnd):
            data_end_seen = True
        elif isinstance(record, Footer):
            footer_seen = True
        else:
            on_record(record)
        good = fh.tell()

    if not header_seen:
        why = stop_reason or "no header record"
        raise LogError(f"log {path}: damaged MCAP file, nothing readable after the magic: {why}")

    out.complete = footer_seen and stop_reason is None
    warnings: list[str] = []
    if not out.complete:
        if data_end_seen and not footer_seen and unfinished:
            stop_reason = f"the data section is complete but the summary/footer is missing ({stop_reason})"
        state = "unfinished (writer stopped early?)" if unfinished else "damaged"
        warnings.append(
            f"log {path} is {state}: read {len(out.cycles)} cycles, {len(out.frames)} frames, "
            f"stopped at byte {good} of {size}: {stop_reason}"
        )
    for topic, n in sorted(skipped_topics.items()):
        warnings.append(f"skipped {n} messages on unknown topic {topic}")
    for (topic, name), n in sorted(skipped_schema.items()):
        warnings.append(
            f"skipped {n} messages on {topic} with unknown schema {name!r} (expected {SCHEMA_NAMES[topic]!r})"
        )
    for (topic, enc), n in sorted(skipped_encoding.items()):
        warnings.append(f"skipped {n} messages on {topic} with message encoding {enc!r} (expected 'json')")
    for topic, n in sorted(undecodable.items()):
        warnings.append(f"skipped {n} undecodable messages on {topic}")
    if unknown_channel:
        warnings.append(f"skipped {unknown_channel} messages on channels never defined in the file")
    out.warnings = warnings
    out.warning = "; ".join(warnings) if warnings else None
    return out


_JSON_TYPES: dict[str, frozenset[type]] = {
    "number": frozenset({int, float}),
    "integer": frozenset({int}),
    "string": frozenset({str}),
    "boolean": frozenset({bool}),
}
_NOT_NULL = frozenset({"cycle", "t", "stepped", "adapt", "restart"})
# Exact types, as json.loads makes them (so True is not taken for an integer); null where allowed
# (older logs wrote null where a field now is absent).
_ACCEPTED: dict[str, frozenset[type]] = {
    name: _JSON_TYPES[typ] | (frozenset() if name in _NOT_NULL else frozenset({type(None)}))
    for name, (typ, _) in CYCLE_FIELDS.items()
}
_ALWAYS: frozenset[str] = frozenset(REQUIRED[TOPIC_CYCLE]) - {"wall_time"}
"""Cycle fields that have a value in every record (older logs lack ``wall_time``); the others
(``state_age``, ``x1``, ``u1``, ...) are absent when they have none, as null once meant."""


def check_cycles(
    contents: LogContents, required: Collection[str], when_stepped: Collection[str] = ()
) -> None:
    """Refuse cycle records a reader cannot use, with ``LogError`` naming log, record and field.

    A field in ``required`` is missing, or one in ``when_stepped`` from a cycle that used a
    state (which must then hold x1 and x2 if they are asked for), or a field of
    ``CYCLE_FIELDS`` holds a value of the wrong type. A field that may have no value (not
    always written: see ``hil.log.recorder.REQUIRED``) may be absent or, in older logs, null: it
    stands for NaN or "none". Other fields are left alone.
    """
    stepped_needs = (*required, *when_stepped)
    needs_state = "x1" in when_stepped or "x2" in when_stepped
    for i, rec in enumerate(contents.cycles):
        for name, v in rec.items():
            accepted = _ACCEPTED.get(name)
            if accepted is not None and type(v) not in accepted:
                typ = CYCLE_FIELDS[name][0]
                raise LogError(f"log {contents.path}: cycle record {i}: '{name}' is {v!r}, expected a {typ}")
        stepped = rec.get("stepped") is True
        for name in stepped_needs if stepped else required:
            if name not in rec and name in _ALWAYS:
                raise LogError(f"log {contents.path}: cycle record {i} has no field '{name}'")
        if stepped and needs_state and (rec.get("x1") is None or rec.get("x2") is None):
            raise LogError(f"log {contents.path}: cycle record {i} used a state but holds no x1, x2")


def _float(v: Any) -> float:
    if v is None:
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def cycles_to_trace(contents: LogContents, label: str) -> Trace:
    """The cycles that used a state, as a ``Trace`` (columns ``hil.trace.COLUMNS``; null -> NaN)."""
    trace = Trace.from_cycle_records(contents.cycles, label)
    trace.meta.update({"log": contents.path, "log_complete": contents.complete, **contents.metadata})
    return trace


def plant_cycles(steps: list[dict]) -> list[dict]:
    """A plant's log (``hil plant``: ``/hil/plant_step``) as the cycle records that ``hil
    report`` and ``hil export`` read: y and x2 the plant's true state, u the command it
    applied, the fault estimate the controller's status frames gave, SAFE where the plant
    applied its safe command; the loop figures are the plant's (its wake and compute). The
    step's own fields the cycle has no place for follow under their names (``alive``,
    ``x1_measured``, ``command_cycle``, ``command_age``, ``safe``, ...: which command drove
    the step), so that ``hil export --format csv`` keeps them."""
    out = []
    for s in steps:
        rec = {
            "cycle": s["step"], "t": s["t"], "plant_step": s["step"], "deadline": s["deadline"],
            "wake": s["wake"], "lateness": s["lateness"], "compute": s["compute"], "state_age": s.get("command_age"),
            "x1": s["x1"], "x2": s["x2"], "f": s["f"], "u": s["u"], "s": s.get("s"),
            "fault_estimate": s.get("fault_estimate"), "mode": "SAFE" if s["safe"] else "RUN",
            "stepped": True, "adapt": False, "restart": False, "command_fault": False,
            "wall_time": s.get("wall_time"),
        }  # fmt: skip
        rec.update((k, v) for k, v in s.items() if k not in rec and k != "step")
        out.append({k: v for k, v in rec.items() if v is not None})
    return out
