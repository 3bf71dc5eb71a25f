"""What hil changes in mcap's ``Writer`` (mcap 1.x), each change byte for byte the file the
library writes (``tests/test_mcap_writer.py`` writes the same records both ways):

* a chunk ended on demand (``end_chunk``), inside the loop's idle time;
* the chunk index kept as packed records, not an object per chunk (``_PackedChunkIndexes``);
* a message added in one ``struct.pack`` instead of the library's five writes and a
  ``Message`` object (``FittedWriter``): 1.7-2.4 against 7.8-8.5 us a message measured alone,
  which a lockstep run pays five times a step in the writer thread, on the loop's interpreter
  lock.

Each reaches for private, name-mangled parts of the writer; a writer without them (another
version) is left as the library made it.
"""

from __future__ import annotations

import struct
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import Writer

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time
_MESSAGE_FIELDS = _MESSAGE.size - 9  # the record's length counts what follows opcode and length
_OPCODE = int(Opcode.MESSAGE)


def end_chunk(writer: Writer) -> None:
    """End the MCAP chunk in progress and flush the file object to the OS (no fsync).

    ``mcap.writer.Writer.flush()`` (mcap 1.6) does exactly that. Versions without it only
    have the name-mangled private ``__finalize_chunk``; fall back to it there (the caller
    flushes the file object itself after every pass).
    """
    flush = getattr(writer, "flush", None)
    if flush is not None:
        flush()
    else:  # pragma: no cover - older mcap
        writer._Writer__finalize_chunk()  # type: ignore[attr-defined]


class _PackedChunkIndexes:
    """The chunk index of one MCAP file as its records' bytes: what a writer keeps per chunk.

    ``mcap.writer.Writer`` keeps a ``ChunkIndex`` object per chunk until ``finish()`` writes
    them into the summary section: ~550 B of Python objects per chunk (a dataclass and a dict
    of message index offsets), i.e. ~5 MB an hour of one unsplit log at 2-3 chunks a second.
    This list stand-in keeps each one as the record ``finish()`` would write (~120 B with the
    five channels) and writes them back verbatim, so the file is byte for byte the same.
    """

    __slots__ = ("_n", "_records")

    def __init__(self) -> None:
        self._records = bytearray()
        self._n = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._records += builder.end()
        self._n += 1

    def __len__(self) -> int:
        return self._n

    @property
    def nbytes(self) -> int:
        """Bytes of index kept (the records; the bytearray's own overhead is fixed)."""
        return len(self._records)

    def __iter__(self):  # finish(): ``for index in chunk_indices: index.write(summary_builder)``
        if self._n:
            yield self

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self._records)


def _pack_chunk_indexes(writer: Writer) -> None:
    """Make ``writer`` keep its chunk index packed (``_PackedChunkIndexes``).

    The index is a private list of mcap's ``Writer`` (``__chunk_indices``, mcap 1.x); a
    writer that has no such empty list (another version) is left as it is.
    """
    name = "_Writer__chunk_indices"
    current = getattr(writer, name, None)
    if isinstance(current, list) and not current:
        setattr(writer, name, _PackedChunkIndexes())


def _has_fast_parts(writer: Writer) -> bool:
    builder = getattr(writer, "_Writer__chunk_builder", None)
    return (
        hasattr(writer, "_Writer__statistics")
        and hasattr(writer, "_Writer__maybe_finalize_chunk")
        and all(hasattr(builder, a) for a in ("message_indices", "record_writer", "num_messages"))
    )


class FittedWriter(Writer):
    """mcap's ``Writer`` with the packed chunk index and (``fast``) the one-pack message.

    A subclass, not a method set on the instance: a writer holding a closure over its own
    parts is a reference cycle, and the loop keeps the collector paused, so every file of a
    split log would stay in memory until the run ends."""

    def __init__(self, *args: Any, fast: bool = True, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _pack_chunk_indexes(self)
        self._fast = fast and _has_fast_parts(self)

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if builder.num_messages == 0 or log_time < builder.message_start_time:
            builder.message_start_time = log_time
        if log_time > builder.message_end_time:
            builder.message_end_time = log_time
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = builder.record_writer._buffer  # the chunk's records (a new buffer after each chunk)
        index.records.append((log_time, buf.tell()))
        builder.num_messages += 1
        buf.write(_MESSAGE.pack(_OPCODE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]
