"""MCAP flight recorder and log reader: round trip, crash safety, overflow, damaged files."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import version
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from hil.log.reader import LogContents, LogError, cycles_to_trace, read_log
from hil.log.recorder import CYCLE_FIELDS, SCHEMA_NAMES, TOPICS, Recorder, run_metadata
from hil.trace import COLUMNS

ROOT = Path(__file__).resolve().parent.parent

SPECIAL = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1e-300,
    -1e300,
    1.7976931348623157e308,
]
SPECIAL += [0.1, 1 / 3, -2.5e-7, 123456789.123456789, math.pi]
MODES = ["nominal", "fault_tolerant", "degraded", "safe_stop"]
ATTACHMENTS = {
    "config.toml": b'[run]\nseed = 7\nname = "r\xc3\xa9sum\xc3\xa9"\n',
    "hil.dbc": b'VERSION ""\n\nBO_ 256 PlantState: 8 Plant\n' * 20,
    "blob.bin": bytes(range(256)) * 3,  # not UTF-8: stored as application/octet-stream
}


def _float(rng: random.Random, i: int) -> float:
    if i % 7 == 0:
        return SPECIAL[(i // 7) % len(SPECIAL)]
    return rng.choice(
        [rng.gauss(0, 1), rng.uniform(-1e6, 1e6), rng.gauss(0, 1) * 10 ** rng.randint(-300, 300)]
    )


def make_cycle(rng: random.Random, i: int) -> dict:
    opt = lambda v: None if i % 11 == 3 else v  # noqa: E731
    return {
        "cycle": i,
        "t": i * 0.01,
        "plant_step": opt(i * 10 + 3),
        "deadline": i * 0.01,
        "wake": i * 0.01 + rng.uniform(0, 1e-3),
        "lateness": _float(rng, i + 1),
        "compute": rng.uniform(1e-6, 1e-3),
        "state_age": opt(_float(rng, i + 2)),
        "x1": opt(_float(rng, i + 3)),
        "x2": opt(_float(rng, i + 4)),
        "f": opt(_float(rng, i + 5)),
        "u": _float(rng, i),
        "u1": _float(rng, i + 6),
        "u2": _float(rng, i + 8),
        "s": _float(rng, i + 9),
        "fhat": _float(rng, i + 10),
        "fault_estimate": _float(rng, i + 12),
        "mode": MODES[i % 4],
        "stepped": i % 2 == 0,
        "adapt": i % 3 != 0,
        "restart": i % 97 == 5,
    }


def make_frame(rng: random.Random, i: int) -> dict:
    rejected = i % 13 == 4
    return {
        "timestamp": 1_700_000_000.0 + i * 0.0025,
        "id": [0x100, 0x101, 0x102, 0x103, 0x7FF][i % 5],
        "dlc": 8,
        "data": rng.randbytes(8).hex(),
        "direction": "tx" if i % 4 == 1 else "rx",
        "kind": None
        if rejected
        else ["plant_state", "actuator_command", "fault_truth", "controller_status"][i % 4],
        "reject": ["bad_crc", "stale", "wrong_length"][i % 3] if rejected else None,
    }


def _written(records: list[dict], renamed: dict[str, str] | None = None) -> list[dict]:
    """What the recorder writes of hook records: no None fields, old names renamed."""
    renamed = renamed or {}
    return [{renamed.get(k, k): v for k, v in r.items() if v is not None} for r in records]


def _own(records: list[dict], added: tuple[str, ...] = ("t", "wall_time")) -> list[dict]:
    """Records read back without the fields the recorder adds (run time t, wall_time)."""
    return [{k: v for k, v in r.items() if k not in added} for r in records]


def _bits(o):
    """Floats as their exact bit pattern (so -0.0 != 0.0 and every last bit counts)."""
    if isinstance(o, float):
        return ("float", o.hex())
    if isinstance(o, dict):
        return {k: _bits(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_bits(v) for v in o]
    return o


@pytest.fixture(scope="module")
def sample_log(tmp_path_factory):
    """A finished log (many small chunks) and the records written into it."""
    rng = random.Random(42)
    path = tmp_path_factory.mktemp("rec") / "deep" / "dir" / "run.mcap"
    cycles = [make_cycle(rng, i) for i in range(500)]
    frames = [make_frame(rng, i) for i in range(2000)]
    truth = [
        {"step": i * 10, "f": _float(rng, i), "timestamp": 1_700_000_000.0 + i * 0.01} for i in range(500)
    ]
    events = [
        {"time": 0.0, "kind": "mode", "message": "nominal -> fault_tolerant"},
        {"time": 1.25, "kind": "watchdog", "message": "no plant state for 30 ms"},
        {"time": 2.5, "kind": "bus_error", "message": "ERROR-PASSIVE on can0 \u26a0"},
        {"time": 3.0, "kind": "overrun", "message": "cycle 300 late by 4.1 ms"},
    ]
    meta = run_metadata({"seed": "7", "bus": "virtual", "controller": "anneftcs"})
    with Recorder(path, attachments=ATTACHMENTS, metadata=meta, chunk_size=8 * 1024) as rec:
        for i, c in enumerate(cycles):
            rec.cycle(c)
            for f in frames[4 * i : 4 * i + 4]:
                rec.frame(f)
            rec.fault_truth(truth[i])
            if i % 125 == 0:
                rec.event(events[i // 125])
    summary = {"cycles": 500, "rms_e": 0.0123, "phases": [{"start": 0, "rms": 1e-3}], "ok": True}
    rec.close(summary)  # a second close (the with block already closed) does nothing
    return path, dict(cycles=cycles, frames=frames, fault_truth=truth, events=events, meta=meta, rec=rec)


# --------------------------------------------------------------------------------------
# round trip


def test_round_trip_every_record_bit_equal_with_attachments_and_metadata(sample_log):
    path, w = sample_log
    log = read_log(path)
    assert log.complete is True and log.warning is None and log.warnings == []
    assert len(log.cycles) == 500 and len(log.frames) == 2000
    assert len(log.fault_truth) == 500 and len(log.events) == 4
    assert _bits(_own(log.cycles, ("wall_time",))) == _bits(_written(w["cycles"]))
    assert _bits(_own(log.frames, ("t",))) == _bits(_written(w["frames"], {"timestamp": "wall_time"}))
    assert _bits(_own(log.fault_truth)) == _bits(_written(w["fault_truth"], {"timestamp": "mono_time"}))
    assert [{k: e[k] for k in ("kind", "message", "mono_time")} for e in log.events] == _written(
        w["events"], {"time": "mono_time"}
    )
    assert [e["name"] for e in log.events] == [e["kind"] for e in w["events"]]
    # every record carries its run time: a frame, event or fault truth sample the latest cycle's
    assert [f["t"] for f in log.frames] == [c["t"] for c in w["cycles"] for _ in range(4)]
    assert all(isinstance(r["wall_time"], float) for r in log.cycles + log.frames + log.events)
    assert log.attachments == ATTACHMENTS
    assert log.metadata == w["meta"]
    for key in ("hil_version", "git_commit", "python", "numpy", "python_can", "mcap", "host"):
        assert log.metadata[key], key
    assert log.metadata["seed"] == "7" and log.metadata["controller"] == "anneftcs"
    assert log.metadata["mcap"].startswith("1.") and log.metadata["python"] == ".".join(
        map(str, sys.version_info[:3])
    )
    # close() was called twice (context manager, then with a summary): the first one wins
    assert log.summary == {
        "log_dropped": 0,
        "log_counts": {"/can/frames": 2000, "/hil/cycle": 500, "/hil/fault_truth": 500, "/hil/events": 4},
    }
    rec = w["rec"]
    assert rec.counts == {
        "/can/frames": 2000,
        "/hil/cycle": 500,
        "/hil/fault_truth": 500,
        "/hil/events": 4,
        "/hil/summary": 1,
    }
    assert rec.dropped == 0 and rec.closed


def test_summary_passed_to_close_is_written_with_log_dropped(tmp_path):
    path = tmp_path / "s.mcap"
    rec = Recorder(path)
    rec.cycle({"cycle": 0, "t": 0.0})
    rec.close({"rms_e": 0.5, "passed": True, "phases": [1, 2]})
    rec.close({"ignored": 1})  # idempotent
    rec.cycle({"cycle": 1, "t": 0.01})  # after close: ignored, no exception
    log = read_log(path)
    assert log.summary == {
        "rms_e": 0.5,
        "passed": True,
        "phases": [1, 2],
        "log_dropped": 0,
        "log_counts": {"/can/frames": 0, "/hil/cycle": 1, "/hil/fault_truth": 0, "/hil/events": 0},
    }
    assert [c["cycle"] for c in log.cycles] == [0]


def foxglove_schemas(path: str | Path):
    """The MCAP summary of the log at ``path`` and its channels by topic, each checked as
    Foxglove reads it: JSON messages, a JSON Schema of "type": "object" with "properties",
    and one type string per field."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    by_topic = {ch.topic: (ch, summary.schemas[ch.schema_id]) for ch in summary.channels.values()}
    for topic, (channel, schema) in by_topic.items():
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema" and schema.name == SCHEMA_NAMES[topic]
        doc = json.loads(schema.data)
        assert doc["type"] == "object" and isinstance(doc["properties"], dict)
        for prop in doc["properties"].values():
            assert prop.get("type", "object") in {"number", "integer", "string", "boolean", "object"}
    return summary, by_topic


def test_schemas_are_json_schemas_foxglove_can_parse(sample_log):
    """Foxglove needs "type": "object", "properties", and one type string per field."""
    path, _ = sample_log
    summary, by_topic = foxglove_schemas(path)
    assert set(by_topic) == set(TOPICS) - {"/mavlink/frames", "/hil/health", "/hil/plant_step"}  # registered only when used
    cycle_props = json.loads(by_topic["/hil/cycle"][1].data)["properties"]
    assert list(cycle_props) == list(CYCLE_FIELDS) and len(cycle_props) == 25
    assert cycle_props["stepped"]["type"] == "boolean" and cycle_props["mode"]["type"] == "string"
    assert summary.statistics.message_count == 2000 + 500 + 500 + 4 + 1
    assert summary.statistics.chunk_count > 10  # 8 KiB chunks


def test_non_finite_and_numpy_values_are_written_as_valid_json(tmp_path):
    path = tmp_path / "nan.mcap"
    with Recorder(path) as rec:
        rec.cycle(
            {"cycle": 0, "t": 0.0, "x1": math.nan, "x2": math.inf, "u": -math.inf, "s": np.float64(0.25)}
        )
        rec.cycle({"cycle": np.int64(1), "t": np.float32(0.5), "x1": np.float64("nan"), "u": 1.0})
        rec.event({"time": 1.0, "kind": "note", "message": "bytes", "extra": b"\x01\x02"})
    log = read_log(path)
    # non-finite values are left out, as values that are not known at all
    assert _own(log.cycles, ("wall_time",)) == [{"cycle": 0, "t": 0.0, "s": 0.25}, {"cycle": 1, "t": 0.5, "u": 1.0}]
    assert log.events[0]["extra"] == "0102"
    trace = cycles_to_trace(log, "nan run")
    assert len(trace) == 2 and trace.label == "nan run"
    assert np.isnan(trace["x1"]).all() and trace["s"][0] == 0.25 and np.isnan(trace["s"][1])


def test_cycles_to_trace_maps_every_column_of_stepped_cycles_and_none_to_nan(sample_log):
    path, w = sample_log
    trace = cycles_to_trace(read_log(path), "log")
    stepped = [c for c in w["cycles"] if c["stepped"]]
    assert len(trace) == 250 == len(stepped) and set(trace.data) == set(COLUMNS)
    for col in COLUMNS:
        expected = np.array([math.nan if c[col] is None else c[col] for c in stepped])
        np.testing.assert_array_equal(trace[col], expected)
    assert trace.meta["log_complete"] is True and trace.meta["seed"] == "7"


def test_20000_records_enqueued_in_a_burst_are_all_written_without_drops(tmp_path):
    rng = random.Random(1)
    recs = [make_cycle(rng, i) for i in range(20000)]
    with Recorder(tmp_path / "fast.mcap") as rec:
        for r in recs:
            rec.cycle(r)
    assert rec.counts["/hil/cycle"] == 20000 and rec.dropped == 0


def test_recorder_on_an_unwritable_path_is_one_line_log_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(LogError) as err:
        Recorder(blocker / "sub" / "run.mcap")
    assert str(blocker) in str(err.value) and "\n" not in str(err.value)


def test_run_metadata_versions_and_extra_override():
    meta = run_metadata({"seed": 3, "host": "bench-1"})
    assert meta["host"] == "bench-1" and meta["seed"] == "3"
    assert meta["git_commit"] == "unknown" or len(meta["git_commit"]) == 40
    assert all(isinstance(v, str) and v for v in meta.values())
    assert meta["python_can"] == can.__version__ and meta["numpy"] == np.__version__
    assert meta["mcap"] == version("mcap")


# --------------------------------------------------------------------------------------
# crash safety

CHILD = r"""
import sys, time
from hil.log.recorder import Recorder
rec = Recorder(sys.argv[1], attachments={"config.toml": b"seed = 1\n"}, metadata={"seed": "1"})
i = 0
start = time.monotonic()
while True:
    rec.cycle({"cycle": i, "t": i * 0.01, "u": i * 0.5, "mode": "nominal"})
    for k in range(4):
        rec.frame({"timestamp": i * 0.01, "id": 0x100 + k, "dlc": 8, "data": "00" * 8,
                   "direction": "rx", "kind": None, "reject": None})
    i += 1
    print(i, flush=True)
    time.sleep(max(0.0, start + i * 0.01 - time.monotonic()))
"""


@pytest.mark.timing
def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    written = 0
    try:
        deadline = time.monotonic() + 15
        while written < 300 and time.monotonic() < deadline:  # ~3 s at 100 cycles/s
            line = proc.stdout.readline()
            if not line:
                break
            written = int(line)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert written >= 300, "child did not run"
    log = read_log(path)
    assert log.complete is False and log.summary is None
    assert "unfinished" in log.warning and str(path) in log.warning and "stopped at byte" in log.warning
    # at most chunk_seconds (0.5 s) + one writer poll is lost; allow a full second
    assert len(log.cycles) >= written - 100, (len(log.cycles), written)
    assert [c["cycle"] for c in log.cycles] == list(range(len(log.cycles)))
    assert len(log.frames) >= 4 * len(log.cycles) - 4
    assert log.attachments == {"config.toml": b"seed = 1\n"} and log.metadata == {"seed": "1"}


# --------------------------------------------------------------------------------------
# queue full


def test_full_queue_drops_counts_warns_once_and_reports_in_summary(tmp_path, capfd):
    path = tmp_path / "full.mcap"
    rec = Recorder(path, queue_size=10)
    entered, release = threading.Event(), threading.Event()
    real_write = rec._write

    def slow_write(item):
        entered.set()
        release.wait(10)
        real_write(item)

    rec._write = slow_write  # the writer thread looks the method up per record
    rec.cycle({"cycle": 0})
    assert entered.wait(5)  # the writer holds record 0 and is stuck writing it
    for i in range(1, 101):
        rec.cycle({"cycle": i})  # 10 fit in the queue, 90 are dropped
    assert rec.dropped == 90
    err = capfd.readouterr().err
    assert err.count("hil: WARNING: log queue full") == 1 and "1 records dropped" in err
    rec._last_warning -= 1.5  # a second later the next drop warns again, with the count
    rec.cycle({"cycle": 101})
    err = capfd.readouterr().err
    assert err.strip() == "hil: WARNING: log queue full, 91 records dropped"
    release.set()
    rec.close({"note": "x"})
    log = read_log(path)
    assert [c["cycle"] for c in log.cycles] == list(range(11))
    assert log.summary["log_dropped"] == 91 and log.summary["note"] == "x"
    assert log.summary["log_counts"]["/hil/cycle"] == 11


def test_writer_failure_drops_with_a_warning_and_close_raises_log_error(tmp_path, capfd):
    path = tmp_path / "diskfull.mcap"
    rec = Recorder(path, attachments={"config.toml": b"a = 1\n"})

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    rec._writer.add_message = disk_full
    rec.cycle({"cycle": 0})
    rec._thread.join(5)
    assert not rec._thread.is_alive()
    rec.cycle({"cycle": 1})  # never raises in the caller's loop
    assert rec.dropped == 1
    err = capfd.readouterr().err
    assert "log writer failed" in err and "No space left on device" in err
    with pytest.raises(LogError) as exc:
        rec.close()
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)
    rec.close()  # idempotent: the error is reported once
    log = read_log(path)  # what was written before the failure is still readable
    assert log.complete is False and log.attachments == {"config.toml": b"a = 1\n"}


def test_exception_in_with_block_propagates_and_is_noted_in_summary(tmp_path):
    path = tmp_path / "boom.mcap"
    with pytest.raises(RuntimeError, match="boom"), Recorder(path) as rec:
        rec.cycle({"cycle": 0})
        raise RuntimeError("boom")
    log = read_log(path)
    assert log.complete and log.summary["log_aborted_by"] == "RuntimeError: boom"


# --------------------------------------------------------------------------------------
# damaged and wrong inputs


def _cut(src: Path, dst: Path, n: int) -> Path:
    dst.write_bytes(src.read_bytes()[:n])
    return dst


def _expect_error(path: Path, *words: str) -> str:
    with pytest.raises(LogError) as err:
        read_log(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def test_missing_file_is_log_error(tmp_path):
    _expect_error(tmp_path / "nope.mcap", "no such file")


def test_directory_is_log_error(tmp_path):
    _expect_error(tmp_path, "directory")


def test_text_file_is_log_error_bad_magic(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("cycle,t,u\n0,0.0,1.0\n")
    _expect_error(p, "not an MCAP file")


def test_empty_file_is_log_error(tmp_path):
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    _expect_error(p, "empty")


def test_file_cut_inside_the_magic_is_log_error(sample_log, tmp_path):
    _expect_error(_cut(sample_log[0], tmp_path / "five.mcap", 5), "too short")


def test_file_cut_inside_the_header_record_is_log_error(sample_log, tmp_path):
    _expect_error(_cut(sample_log[0], tmp_path / "hdr.mcap", 14), "damaged")


def test_garbage_after_the_magic_is_log_error(tmp_path):
    p = tmp_path / "garbage.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + random.Random(3).randbytes(5000))
    _expect_error(p, "damaged")


def test_file_cut_in_the_middle_of_the_data_reads_a_prefix_with_a_warning(sample_log, tmp_path):
    path, w = sample_log
    size = path.stat().st_size
    log = read_log(_cut(path, tmp_path / "half.mcap", size // 2))
    assert isinstance(log, LogContents) and log.complete is False
    assert 50 < len(log.cycles) < 500
    assert _bits(_own(log.cycles, ("wall_time",))) == _bits(_written(w["cycles"][: len(log.cycles)]))
    frames = _written(w["frames"][: len(log.frames)], {"timestamp": "wall_time"})
    assert _bits(_own(log.frames, ("t",))) == _bits(frames)
    assert log.attachments == ATTACHMENTS and log.summary is None
    assert "unfinished" in log.warning and "cut off" in log.warning and f"of {size // 2}:" in log.warning
    assert f"read {len(log.cycles)} cycles" in log.warning and "\n" not in log.warning


def test_file_without_summary_and_footer_reads_everything_with_a_warning(sample_log, tmp_path):
    """Killed between the last chunk and the summary: all data, complete False."""
    path = sample_log[0]
    raw = path.read_bytes()
    # Footer (29 bytes) + magic (8) end the file; the summary section starts right after
    # the 13-byte DataEnd record that ends the data section.
    footer = raw[-37:-8]
    assert footer[0] == 0x02
    data_end = int.from_bytes(footer[9:17], "little") - 13
    assert raw[data_end] == 0x0F
    log = read_log(_cut(path, tmp_path / "nofooter.mcap", data_end))
    assert log.complete is False and len(log.cycles) == 500 and len(log.frames) == 2000
    assert "unfinished" in log.warning and "without summary or footer" in log.warning
    log = read_log(_cut(path, tmp_path / "nofooter2.mcap", data_end + 13 + 40))
    assert log.complete is False and len(log.cycles) == 500 and log.summary is not None
    assert "unfinished" in log.warning


def _chunk_data_near_middle(raw: bytes) -> int:
    """Offset of a byte in the compressed records of the first chunk from the middle of the
    file on (MCAP records: opcode u8, length u64; a chunk's records follow its header), so
    that the flip hits CRC-protected data whatever the layout (a MessageIndex is not)."""
    pos = 8  # magic
    while pos < len(raw) - 8:
        op, length = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        if op == 0x06 and pos + 9 + length > len(raw) // 2:  # Chunk
            p = pos + 9 + 8 + 8 + 8 + 4  # start, end, uncompressed size, CRC
            p += 4 + int.from_bytes(raw[p : p + 4], "little")  # compression name
            records = int.from_bytes(raw[p : p + 8], "little")
            return p + 8 + records // 2
        pos += 9 + length
    raise AssertionError("no chunk after the middle of the file")


def test_flipped_byte_in_a_chunk_stops_there_as_damaged(sample_log, tmp_path):
    path, w = sample_log
    raw = bytearray(path.read_bytes())
    pos = _chunk_data_near_middle(raw)
    raw[pos] ^= 0xFF
    p = tmp_path / "flipped.mcap"
    p.write_bytes(bytes(raw))
    log = read_log(p)
    assert log.complete is False and "damaged" in log.warning
    assert len(log.cycles) < 500
    assert _bits(_own(log.cycles, ("wall_time",))) == _bits(_written(w["cycles"][: len(log.cycles)]))


def test_unknown_topics_and_schemas_are_skipped_with_warnings(tmp_path):
    p = tmp_path / "foreign.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        s_ok = w.register_schema("hil.Cycle", "jsonschema", b'{"type":"object","properties":{}}')
        s_bad = w.register_schema("other.Thing", "jsonschema", b'{"type":"object","properties":{}}')
        c_ok = w.register_channel("/hil/cycle", "json", s_ok)
        c_foreign = w.register_channel("/tf", "json", s_ok)
        c_badschema = w.register_channel("/hil/events", "json", s_bad)
        for i in range(3):
            w.add_message(c_ok, log_time=i, publish_time=i, data=json.dumps({"cycle": i}).encode())
            w.add_message(c_foreign, log_time=i, publish_time=i, data=b"{}")
            w.add_message(c_badschema, log_time=i, publish_time=i, data=b"{}")
        w.add_message(c_ok, log_time=9, publish_time=9, data=b"not json")
        w.finish()
    log = read_log(p)
    assert log.complete is True and [c["cycle"] for c in log.cycles] == [0, 1, 2] and log.events == []
    assert log.warnings == [
        "skipped 3 messages on unknown topic /tf",
        "skipped 3 messages on /hil/events with unknown schema 'other.Thing' (expected 'foxglove.Log')",
        "skipped 1 undecodable messages on /hil/cycle",
    ]
    assert log.warning == "; ".join(log.warnings)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0, 1), flip=st.one_of(st.none(), st.floats(0, 1)), value=st.integers(1, 255))
def test_any_truncation_or_byte_flip_is_a_prefix_or_a_log_error(sample_log, tmp_path, cut, flip, value):
    path, w = sample_log
    raw = bytearray(path.read_bytes())
    raw = raw[: int(cut * len(raw))]
    if flip is not None and raw:
        raw[min(int(flip * len(raw)), len(raw) - 1)] ^= value
    p = tmp_path / "fuzz.mcap"
    p.write_bytes(bytes(raw))
    try:
        log = read_log(p)
    except LogError as exc:
        assert "\n" not in str(exc) and str(p) in str(exc)
        return
    if log.warning is not None:
        assert "\n" not in log.warning
    n = len(log.cycles)
    if flip is None:  # truncation only: exactly a prefix, and complete only if nothing is cut
        assert log.complete is (len(raw) == path.stat().st_size)
        assert log.complete is (log.warning is None)
        assert _bits(_own(log.cycles, ("wall_time",))) == _bits(_written(w["cycles"][:n]))
    else:  # a flip may land in a CRC-less part; counts still never exceed what was written
        assert n <= 500 and len(log.frames) <= 2000


def test_writer_still_writes_everything_while_the_loop_says_it_is_busy(tmp_path):
    rng = random.Random(5)
    path = tmp_path / "busy.mcap"
    with Recorder(path) as rec:
        rec.loop_busy(True)  # a loop that never sleeps must not starve the log
        for i in range(40):
            rec.cycle(make_cycle(rng, i))
    assert rec.counts["/hil/cycle"] == 40 and rec.dropped == 0
    assert [c["cycle"] for c in read_log(path).cycles] == list(range(40))


def test_a_tap_gets_every_message_with_the_files_bytes_and_log_time_and_a_failing_tap_is_dropped(tmp_path):
    # The live view serves the log's own messages from the tap (hil.live.session).
    path = tmp_path / "tap.mcap"
    tapped: list[tuple[str, bytes, int]] = []
    rec = Recorder(path)
    rec.tap = lambda topic, shaped, data, log_time: tapped.append((topic, data, log_time))
    rng = random.Random(5)
    for i in range(500):
        rec.cycle(make_cycle(rng, i))
        rec.event({"time": float(i), "kind": "overrun", "message": f"cycle {i}"})
    rec.close({"passed": True})
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        written = [(ch.topic, msg.data, msg.log_time) for _, ch, msg in make_reader(fh).iter_messages()]
    assert len(tapped) == 1001 and tapped == written  # 500 cycles, 500 events, the summary

    def broken(*_):
        raise RuntimeError("a live server gone wrong")

    rec = Recorder(tmp_path / "broken.mcap")
    rec.tap = broken
    for i in range(100):
        rec.cycle({"cycle": i, "t": i * 0.01})
    rec.close()
    assert rec.tap is None and rec.counts["/hil/cycle"] == 100 and rec.encode_errors == 0
    assert len(read_log(tmp_path / "broken.mcap").cycles) == 100


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=6), _json_values, max_size=8), st.booleans())
def test_the_fast_encoder_writes_what_the_standard_librarys_json_writes(rec, strict):
    # orjson where it can; the values (NaN, infinity, None, huge integers included) are those
    # the standard library's encoding gives, which the log has always written.
    from hil.log.encoding import encode_json, encode_record

    def no_constants(name):  # NaN, Infinity: not JSON, and Foxglove's JSON.parse refuses them
        raise AssertionError(f"{name} written")

    assert json.loads(encode_record(rec, strict), parse_constant=no_constants) == json.loads(encode_json(rec, strict))


def test_drain_returns_once_every_record_passed_so_far_is_written_and_false_after_close(tmp_path):
    # The live view's last health record counts the cycles the log's writer has tapped.
    rec = Recorder(tmp_path / "drain.mcap")
    tapped = []
    rec.tap = lambda topic, shaped, data, log_time: tapped.append(topic)
    for i in range(5000):
        rec.cycle({"cycle": i, "t": i * 0.01})
    assert rec.drain(10.0) is True
    assert rec.counts["/hil/cycle"] == 5000 and len(tapped) == 5000
    rec.close()
    assert rec.drain(1.0) is False and len(read_log(tmp_path / "drain.mcap").cycles) == 5000
