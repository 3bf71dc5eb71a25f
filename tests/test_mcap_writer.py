"""hil's changes to mcap's Writer (``hil.log.mcapwriter``) write the very file the library writes."""

from __future__ import annotations

import io

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hil.log.mcapwriter import FittedWriter


def write(fit: dict | None, chunk_size: int = 1024) -> bytes:
    """3000 messages on 3 channels, log times out of order now and then, sequences, chunks ended
    on size and on demand: the library's writer, or one fitted with ``fit``."""
    out = io.BytesIO()
    kind = Writer if fit is None else FittedWriter
    w = kind(out, chunk_size=chunk_size, compression=CompressionType.ZSTD, **(fit or {}))
    w.start(profile="", library="test")
    schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    channels = [w.register_channel(topic=f"/{i}", message_encoding="json", schema_id=schema) for i in range(3)]
    for k in range(3000):
        t = 1_000_000 + k * 1000 - (5000 if k % 7 == 3 else 0)  # a record logged before the last
        w.add_message(channels[k % 3], log_time=t, data=b'{"k":%d}' % k, publish_time=t + 1, sequence=k % 11)
        if k % 500 == 0:
            w.flush()
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize(
    ("what", "fit"), [("the packed chunk index", {"fast": False}), ("the one-pack message and the index", {})]
)
def test_the_fitted_writer_writes_the_very_same_file(what, fit):
    library = write(None)
    assert write(fit) == library, what
    summary = make_reader(io.BytesIO(library)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 30
    assert summary.statistics.message_count == 3000
    assert summary.statistics.message_start_time == 1_000_000 - 2000  # k = 3: 1003000 - 5000
    messages = list(make_reader(io.BytesIO(write(fit))).iter_messages(log_time_order=False))
    assert [m.sequence for _, _, m in messages[:12]] == [k % 11 for k in range(12)]
    assert [m.data for _, _, m in messages[-2:]] == [b'{"k":2998}', b'{"k":2999}']


def test_the_one_pack_message_is_used_on_this_mcap_and_the_same_with_unbounded_chunks():
    assert FittedWriter(io.BytesIO(), chunk_size=1024)._fast, "this mcap's Writer lacks the parts: it falls back"
    unbounded = 2**62
    assert write({}, chunk_size=unbounded) == write(None, chunk_size=unbounded)


def test_a_writer_without_the_private_parts_keeps_the_library_s_add_message(monkeypatch):
    import hil.log.mcapwriter as m

    monkeypatch.setattr(m, "_has_fast_parts", lambda w: False)  # what another mcap version may be
    w = FittedWriter(io.BytesIO(), chunk_size=1024)
    assert w._fast is False
