"""The records of an MCAP chunk, read with ``struct`` over the decompressed bytes.

mcap's ``breakup_chunk`` reads a chunk through a byte stream, one small ``read`` per field
(about 30 calls per message): reading a 30 s log spent most of its time there. A message
record is fixed fields and its data (the MCAP specification, "Message"), so it is unpacked in
one call; the rare schema and channel records are still read by mcap's own record classes.
The chunk's CRC is checked as ``breakup_chunk(validate_crc=True)`` does.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from io import BytesIO
from typing import Final

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema
from mcap.stream_reader import CRCValidationError

_HEAD: Final = struct.Struct("<BQ")  # opcode, record length
_MESSAGE: Final = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def chunk_bytes(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and checked against its CRC."""
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk decompresses to {len(data)} bytes, not the {chunk.uncompressed_size} it states")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(expected=chunk.uncompressed_crc, actual=zlib.crc32(data), record=chunk)
    return data


def read_chunk(
    chunk: Chunk,
    on_message: Callable[[int, bytes], None],
    on_schema: Callable[[Schema], None],
    on_channel: Callable[[Channel], None],
) -> None:
    """Every record of the chunk in order: messages as (channel id, data); schemas, channels.

    The whole chunk is checked before any record is handed on (``ValueError`` for a record
    that runs past the chunk's end): a damaged chunk adds nothing.
    """
    data = chunk_bytes(chunk)
    end = len(data)
    # (channel id, data) for a message; (-1, schema); (-2, channel)
    records: list[tuple[int, object]] = []
    pos = 0
    while pos < end:
        if pos + _HEAD.size > end:
            raise ValueError(f"record header at byte {pos} of the chunk cut off at {end}")
        opcode, length = _HEAD.unpack_from(data, pos)
        start = pos + _HEAD.size
        pos = start + length
        if pos > end:
            raise ValueError(f"record at byte {start - _HEAD.size} of the chunk runs past its end ({end})")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE.size:
                raise ValueError(f"message record at byte {start - _HEAD.size} of the chunk too short ({length})")
            records.append((_MESSAGE.unpack_from(data, start)[0], data[start + _MESSAGE.size : pos]))
        elif opcode == Opcode.SCHEMA:
            records.append((-1, Schema.read(ReadDataStream(BytesIO(data[start:pos])))))
        elif opcode == Opcode.CHANNEL:
            records.append((-2, Channel.read(ReadDataStream(BytesIO(data[start:pos])))))
        # any other record in a chunk is skipped, as breakup_chunk does
    for key, value in records:
        if key >= 0:
            on_message(key, value)  # type: ignore[arg-type]
        elif key == -1:
            on_schema(value)  # type: ignore[arg-type]
        else:
            on_channel(value)  # type: ignore[arg-type]
