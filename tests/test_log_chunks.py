"""hil.log.chunks reads a chunk's records as mcap's own breakup_chunk does, only faster."""

from __future__ import annotations

import random
import zlib
from dataclasses import replace

import pytest
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from hil.log.chunks import read_chunk
from hil.log.recorder import Recorder


def chunks_of(path) -> list[Chunk]:
    with open(path, "rb") as fh:
        return [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]


def both_ways(chunk: Chunk) -> tuple[list, list]:
    mine: list = []
    read_chunk(chunk, lambda cid, data: mine.append(("m", cid, bytes(data))), mine.append, mine.append)
    theirs = [
        ("m", r.channel_id, bytes(r.data)) if isinstance(r, Message) else r
        for r in breakup_chunk(chunk, validate_crc=True)
    ]
    return mine, theirs


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    rng = random.Random(3)
    path = tmp_path_factory.mktemp("chunks") / "run.mcap"
    with Recorder(path, chunk_size=4 * 1024) as rec:
        for i in range(400):
            rec.cycle({"cycle": i, "t": i * 0.01, "u": rng.uniform(-5, 5), "mode": "RUN"})
            rec.frame({"t": i * 0.01, "id": 0x100 + i % 3, "dlc": 8, "data": rng.randbytes(8).hex()})
            if i % 100 == 0:
                rec.event({"time": i * 0.01, "kind": "note", "message": f"at {i} \u26a0"})
    return path


def test_every_chunk_of_a_log_gives_the_records_breakup_chunk_gives_in_the_same_order(log):
    chunks = chunks_of(log)
    assert len(chunks) >= 10
    total = 0
    for chunk in chunks:
        mine, theirs = both_ways(chunk)
        assert mine == theirs
        total += sum(1 for r in mine if isinstance(r, tuple))
    assert total >= 400 * 2 + 4  # every cycle and frame, and the events
    assert any(isinstance(r, (Schema, Channel)) for c in chunks for r in both_ways(c)[0])


def test_an_uncompressed_chunk_reads_as_its_compressed_original(log):
    chunk = chunks_of(log)[0]
    import zstandard

    data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    plain = replace(chunk, compression="", data=data)
    assert both_ways(plain)[0] == both_ways(chunk)[0]


@pytest.mark.parametrize("cut", [1, 5, 17, 30])
def test_a_chunk_cut_short_inside_a_record_is_refused_before_any_record_is_handed_on(log, cut):
    chunk = chunks_of(log)[1]
    import zstandard

    data = zstandard.decompress(chunk.data, chunk.uncompressed_size)[:-cut]
    short = replace(chunk, compression="", data=data, uncompressed_size=len(data), uncompressed_crc=zlib.crc32(data))
    seen: list = []
    with pytest.raises(ValueError, match="chunk"):
        read_chunk(short, lambda *a: seen.append(a), seen.append, seen.append)
    assert seen == []


def test_a_chunk_whose_crc_does_not_match_is_refused(log):
    chunk = chunks_of(log)[0]
    bad = replace(chunk, uncompressed_crc=(chunk.uncompressed_crc + 1) & 0xFFFFFFFF)
    with pytest.raises(CRCValidationError):
        read_chunk(bad, lambda *a: None, lambda s: None, lambda c: None)


def test_message_json_is_read_by_orjson_and_what_it_refuses_by_the_standard_library():
    import math

    from hil.log.reader import _loads

    assert _loads(b'{"u": 0.1, "mode": "RUN", "k": [1, 2]}') == {"u": 0.1, "mode": "RUN", "k": [1, 2]}
    nan = _loads(b'{"x": NaN, "y": -Infinity}')
    assert math.isnan(nan["x"]) and nan["y"] == -math.inf
    assert _loads(b'{"n": 123456789012345678901234567890}') == {"n": 123456789012345678901234567890}
    with pytest.raises(ValueError):
        _loads(b'{"x": ')
    assert _loads(b'{"n": [1, -123456789012345678901234567890]}') == {"n": [1, -123456789012345678901234567890]}
    assert _loads(b'{"x": 0.00012000000000000002}') == {"x": 0.00012000000000000002}
