"""Strict logs (issue 10): every message of every kind of log is valid against its channel's
JSON Schema, checked with the real ``jsonschema`` package (draft 2020-12, as Foxglove's own
MCAP reader checks it), and the log's timeline is the run's.

Logs: a lockstep run, a real-time run (udp, 3 s), a real-time run with SAFE cycles (the
plant paused mid-run), a SIGKILLed run (unfinished file), a MAVLink lockstep run and a
simulation. The udp and MAVLink ones need the private namespace (``tests/netns.sh``).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from hil.cli import main
from hil.log.reader import LogError, read_log
from hil.log.recorder import (
    EVENT_LEVELS,
    FOXGLOVE_LOG_SCHEMA,
    REQUIRED,
    SCHEMA_NAMES,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_SUMMARY,
    TOPICS,
    schema_of,
)
from hil.scenario.config import load_scenario
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns
from tests.procs import plant_children

SEC52 = CONFIGS / "paper_sec5_2.toml"
TS = load_scenario(SEC52).ts
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
MAVLINK_PORT = 14591  # tests/test_mavlink*.py use 14571-14581


@dataclass
class Checked:
    """What validating every message of a log found."""

    counts: Counter[str] = field(default_factory=Counter)  # messages per topic
    errors: list[str] = field(default_factory=list)  # "topic #i: message" of each invalid one
    log_times: dict[str, list[int]] = field(default_factory=dict)
    records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)
    truncated: bool = False  # the file ended before its footer (only with allow_truncated_tail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def span(self) -> float:
        """s from the first to the last logTime of the records (the summary left out)."""
        times = [t for topic, ts in self.log_times.items() if topic != TOPIC_SUMMARY for t in ts]
        return (max(times) - min(times)) / 1e9


def validate(path: Path, *, allow_truncated_tail: bool = False) -> Checked:
    """Every message of ``path`` checked against its own channel's schema, as Foxglove does.

    Read with mcap's streaming reader up to the footer, each chunk decoded and CRC-checked.
    ``allow_truncated_tail`` (a killed run's unfinished file, no summary, no footer) tolerates
    one thing only: a record cut off by the end of the file (reading failed with the whole file
    read), as ``hil.log.reader.read_log`` tells an unfinished file from a damaged one. Anything
    else fails loudly wherever it is: a bad record or chunk, a message that is not JSON, a
    message on a channel or a channel on a schema never written, a schema that is not draft
    2020-12; a message invalid against its schema is collected in ``errors``.
    """
    out = Checked()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    validators: dict[int, Draft202012Validator] = {}
    size = path.stat().st_size
    with open(path, "rb") as fh:
        records = StreamReader(fh, emit_chunks=True, record_size_limit=max(size, 1)).records
        good = 0  # the byte after the last whole record
        while True:
            try:
                record = next(records)
            except StopIteration:  # the footer and the closing magic were read: a finished file
                break
            except Exception as exc:  # EndOfFile, or a short read of a record's fields
                if fh.tell() < size:
                    raise AssertionError(f"{path}: damaged record at byte {good}: {exc!r}") from exc
                if allow_truncated_tail:
                    out.truncated = True
                    break
                raise AssertionError(f"{path}: the file ends before its footer (an unfinished log)") from exc
            inner = [record]
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # a CRC mismatch, a zstd error: damage, whatever the flag
                    raise AssertionError(f"{path}: damaged chunk at byte {good}: {exc!r}") from exc
            good = fh.tell()
            for r in inner:
                _check_record(r, out, schemas, channels, validators)
    return out


def _check_record(
    record: Any,
    out: Checked,
    schemas: dict[int, Schema],
    channels: dict[int, Channel],
    validators: dict[int, Draft202012Validator],
) -> None:
    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        assert record.schema_id in schemas, f"channel {record.topic}: schema {record.schema_id} never written"
        channels[record.id] = record
        doc = json.loads(schemas[record.schema_id].data)
        Draft202012Validator.check_schema(doc)
        out.schemas[record.topic] = doc
        validators[record.id] = Draft202012Validator(doc)
    elif isinstance(record, Message):
        assert record.channel_id in channels, f"message on channel {record.channel_id}, never written"
        topic = channels[record.channel_id].topic
        i = out.counts[topic]
        try:
            msg = json.loads(record.data)
        except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
            raise AssertionError(f"{topic} #{i}: not JSON: {e}") from None
        out.counts[topic] += 1
        out.errors += [f"{topic} #{i}: {e.message}" for e in validators[record.channel_id].iter_errors(msg)]
        out.log_times.setdefault(topic, []).append(record.log_time)
        out.records.setdefault(topic, []).append(msg)


def _assert_strict(checked: Checked, at_least: dict[str, int]) -> None:
    """0 errors; at least ``at_least`` messages per topic; every record has its run time t."""
    assert checked.errors == [], f"{len(checked.errors)} of {checked.total} invalid: {checked.errors[:5]}"
    for topic, n in at_least.items():
        assert checked.counts[topic] >= n, (topic, dict(checked.counts))
    for topic, recs in checked.records.items():
        if topic != TOPIC_SUMMARY:
            assert all(isinstance(r.get("t"), int | float) for r in recs), topic
            assert all(None not in r.values() for r in recs), topic  # absent, never null
    _assert_events_are_foxglove_logs(checked)


def _assert_events_are_foxglove_logs(checked: Checked) -> None:
    events = checked.records.get(TOPIC_EVENTS, [])
    if TOPIC_EVENTS in checked.schemas:
        assert checked.schemas[TOPIC_EVENTS] == FOXGLOVE_LOG_SCHEMA
    foxglove = Draft202012Validator(FOXGLOVE_LOG_SCHEMA)
    for e, log_time in zip(events, checked.log_times.get(TOPIC_EVENTS, [])):
        assert list(foxglove.iter_errors(e)) == []
        assert set(FOXGLOVE_LOG_SCHEMA["properties"]) <= set(e)  # every field, not only valid ones
        assert e["timestamp"]["sec"] * 1_000_000_000 + e["timestamp"]["nsec"] == log_time
        assert e["name"] == e["kind"] and e["level"] == EVENT_LEVELS.get(e["kind"], 3)
        assert e["file"] == "" and e["line"] == 0 and "mono_time" in e


def _hil(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *args],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


# --------------------------------------------------------------------------------------
# the schemas themselves


@pytest.mark.parametrize("topic", TOPICS)
def test_schema_is_draft_2020_12_with_one_type_string_per_field(topic):
    doc = schema_of(topic)
    Draft202012Validator.check_schema(doc)

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            assert not isinstance(node.get("type"), list), f"{topic}: type array {node['type']}"
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(doc)
    required = doc.get("required", [])
    assert required == [f for f in REQUIRED.get(topic, ()) if f in doc["properties"]]
    if topic == TOPIC_EVENTS:
        assert SCHEMA_NAMES[topic] == "foxglove.Log" and doc == FOXGLOVE_LOG_SCHEMA
    if topic == TOPIC_SUMMARY:
        assert doc["additionalProperties"] is True


def test_foxglove_log_schema_is_foxgloves_own():
    """foxglove/schemas, schemas/jsonschema/Log.json, field by field."""
    doc = FOXGLOVE_LOG_SCHEMA
    assert doc["title"] == "Log" and doc["type"] == "object" and "required" not in doc
    assert list(doc["properties"]) == ["timestamp", "level", "message", "name", "file", "line"]
    assert doc["properties"]["timestamp"]["properties"]["nsec"]["maximum"] == 999_999_999
    levels = [(o["title"], o["const"]) for o in doc["properties"]["level"]["oneOf"]]
    assert levels == [("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]
    assert "additionalProperties" not in doc  # hil's own kind, t, mono_time may go along


def test_a_cycle_with_nulls_and_nan_is_valid_once_written(tmp_path):
    """The recorder leaves out None and non-finite values generically (hooks still pass None)."""
    from hil.log.recorder import Recorder

    path = tmp_path / "nulls.mcap"
    with Recorder(path, time_base="run", ts=TS) as rec:
        rec.cycle({"cycle": 0, "t": 0.0, "deadline": 1.0, "wake": 1.0, "lateness": 0.0, "compute": 0.0,
                   "u": 0.0, "mode": "SAFE", "stepped": False, "adapt": False, "restart": False,
                   "command_fault": False, "x1": None, "x2": None, "s": float("nan"), "fhat": float("inf")})  # fmt: skip
        rec.frame({"timestamp": 5.0, "id": 0x120, "dlc": 8, "data": "00" * 8, "direction": "rx",
                   "kind": None, "reject": None})  # fmt: skip
        rec.event({"time": 2.0, "kind": "watchdog", "message": "no state"})
        rec.fault_truth({"step": 3, "f": 0.5, "timestamp": 2.5})
    checked = validate(path)
    _assert_strict(checked, {TOPIC_CYCLE: 1, TOPIC_EVENTS: 1, "/can/frames": 1, "/hil/fault_truth": 1})
    cycle = checked.records[TOPIC_CYCLE][0]
    assert not {"x1", "x2", "s", "fhat"} & set(cycle)
    assert checked.records["/hil/fault_truth"][0]["t"] == pytest.approx(3 * TS)


# --------------------------------------------------------------------------------------
# logs of runs


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("strict") / "lockstep.mcap"
    assert main(["run", str(SEC52), "--bus", "virtual:strict-lockstep", "--lockstep", "--log", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def lockstep_checked(lockstep_log) -> Checked:
    return validate(lockstep_log)


def test_every_message_of_a_lockstep_log_is_valid(lockstep_checked):
    checked = lockstep_checked
    _assert_strict(checked, {TOPIC_CYCLE: 3000, "/can/frames": 12000, "/hil/fault_truth": 3000, TOPIC_EVENTS: 1})
    assert checked.total == sum(checked.counts.values()) >= 18_000
    print(f"lockstep: {checked.total} messages validated, {len(checked.errors)} errors, {dict(checked.counts)}")


def test_lockstep_log_time_span_is_the_run_duration_within_one_ts(lockstep_log, lockstep_checked):
    """Issue 10 test 4: 30 s of run fill 30 s of Foxglove's timeline, however fast it ran."""
    checked = lockstep_checked
    cycles = checked.records[TOPIC_CYCLE]
    duration = cycles[-1]["t"] - cycles[0]["t"] + TS
    assert duration == pytest.approx(30.0, abs=TS / 2)
    assert abs(checked.span() - duration) <= TS * 1.001  # the span ends at the last cycle: one Ts short
    # each cycle at start + t, frames and events at their cycle's: the timeline is the run's
    start = checked.log_times[TOPIC_CYCLE][0] - round(cycles[0]["t"] * 1e9)
    assert all(lt == start + round(c["t"] * 1e9) for lt, c in zip(checked.log_times[TOPIC_CYCLE], cycles, strict=True))
    for topic in ("/can/frames", TOPIC_EVENTS, "/hil/fault_truth"):
        for lt, r in zip(checked.log_times[topic], checked.records[topic], strict=True):
            assert lt == start + round(r["t"] * 1e9), topic
    assert read_log(lockstep_log).metadata["run_kind"] == "lockstep"


def test_sim_log_is_valid_and_spans_the_run_time(tmp_path):
    path = tmp_path / "sim.mcap"
    assert main(["sim", str(SEC52), "--codec", "--log", str(path)]) == 0
    checked = validate(path)
    _assert_strict(checked, {TOPIC_CYCLE: 3000, "/can/frames": 6000})
    assert abs(checked.span() - 30.0) <= TS * 1.001
    frames = checked.records["/can/frames"]
    assert frames[0]["t"] == 0.0 and frames[-1]["t"] == pytest.approx(29.99)
    print(f"sim: {checked.total} messages validated, {len(checked.errors)} errors")


@pytest.mark.timing
def test_real_time_udp_log_is_valid_with_wall_clock_log_times(tmp_path):
    require_private_netns()
    path = tmp_path / "rt.mcap"
    before = time.time_ns()
    assert main(["run", str(SEC52), "--bus", "udp", "--duration", "3", "--allow-skip", "--log", str(path)]) in (0, 1)
    after = time.time_ns()
    checked = validate(path)
    _assert_strict(checked, {TOPIC_CYCLE: 280, "/can/frames": 1000})
    assert all(before <= lt <= after for lts in checked.log_times.values() for lt in lts)
    for lt, c in zip(checked.log_times[TOPIC_CYCLE], checked.records[TOPIC_CYCLE], strict=True):
        assert abs(lt / 1e9 - c["wall_time"]) < 0.05  # logTime: the wall clock at the record
    print(f"real time: {checked.total} messages validated, {len(checked.errors)} errors")


@pytest.mark.timing
def test_log_with_safe_cycles_of_a_paused_plant_is_valid(tmp_path):
    """A real-time run whose plant is SIGSTOPped for 0.4 s: SAFE cycles without a state."""
    require_private_netns()
    path = tmp_path / "safe.mcap"
    run = _hil("run", str(SEC52), "--bus", "udp", "--duration", "4", "--allow-skip", "--log", str(path))
    try:
        end = time.monotonic() + 60
        while not (kids := plant_children(run.pid)) and time.monotonic() < end:
            time.sleep(0.02)
        assert kids, "plant child never started"
        while time.monotonic() < end and run.poll() is None:  # the loop runs: its cycles reach the log
            with contextlib.suppress(LogError):  # not even a header yet
                if len(read_log(path).cycles) >= 50:
                    break
            time.sleep(0.1)
        os.kill(kids[0], signal.SIGSTOP)
        time.sleep(0.4)
        os.kill(kids[0], signal.SIGCONT)
        out, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    checked = validate(path)
    _assert_strict(checked, {TOPIC_CYCLE: 300, TOPIC_EVENTS: 2})
    safe = [c for c in checked.records[TOPIC_CYCLE] if c["mode"] == "SAFE"]
    assert safe, out + err
    assert any("x1" not in c and "x2" not in c for c in safe)  # where the schema says number: absent
    levels = {e["kind"]: e["level"] for e in checked.records[TOPIC_EVENTS]}
    assert levels.get("mode") == 2
    print(f"SAFE: {checked.total} messages validated ({len(safe)} SAFE cycles), {len(checked.errors)} errors")


@pytest.mark.timing
def test_sigkilled_run_leaves_an_unfinished_log_whose_messages_are_valid(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", str(SEC52), "--bus", "virtual", "--log", str(path)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    end = time.monotonic() + 60
    while time.monotonic() < end and proc.poll() is None:  # 150 cycles reached the file, then kill
        with contextlib.suppress(LogError):  # not even a header yet
            if len(read_log(path).cycles) >= 150:
                break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    assert not read_log(path).complete
    with pytest.raises(AssertionError, match="ends before its footer"):
        validate(path)  # strict by default: an unfinished file is not a finished one
    checked = validate(path, allow_truncated_tail=True)
    assert checked.truncated
    _assert_strict(checked, {TOPIC_CYCLE: 150, "/can/frames": 300})
    assert TOPIC_SUMMARY not in checked.counts
    print(f"SIGKILL: {checked.total} messages validated, {len(checked.errors)} errors")


def test_mavlink_lockstep_log_is_valid(tmp_path):
    require_private_netns()
    path = tmp_path / "mav.mcap"
    argv = ["run", str(SEC52), "--bus", f"mavlink:udpin:127.0.0.1:{MAVLINK_PORT}", "--lockstep",
            "--duration", "2", "--no-gcs", "--allow-skip", "--log", str(path)]  # fmt: skip
    assert main(argv) == 0
    checked = validate(path)
    _assert_strict(checked, {TOPIC_CYCLE: 200, "/mavlink/frames": 400})
    assert abs(checked.span() - 2.0) <= TS * 1.001
    print(f"MAVLink: {checked.total} messages validated, {len(checked.errors)} errors")


# --------------------------------------------------------------------------------------
# the checker itself: what it must not let through


def _copy_with(src: Path, dst: Path, damage: Any) -> int:
    """``src`` rewritten by mcap's own writer, message by message, with ``damage(topic, i,
    data)`` (None: unchanged) applied to each; returns how many messages it changed."""
    changed = 0
    counts: Counter[str] = Counter()
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        writer = Writer(fout)
        writer.start()
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, message in make_reader(fin).iter_messages():
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[channel.schema_id], channel.metadata
                )
            data = damage(channel.topic, counts[channel.topic], message.data)
            counts[channel.topic] += 1
            if data is None:
                data = message.data
            else:
                changed += 1
            writer.add_message(channel_ids[channel.id], message.log_time, data, message.publish_time, message.sequence)
        writer.finish()
    return changed


MIDDLE = 1500  # of the lockstep log's 3000 cycles


def test_an_undamaged_copy_is_valid(lockstep_log, lockstep_checked, tmp_path):
    """The rewriting itself changes nothing the checker sees: the damaged copies differ only
    by their damage."""
    copy = tmp_path / "copy.mcap"
    assert _copy_with(lockstep_log, copy, lambda topic, i, data: None) == 0
    checked = validate(copy)
    _assert_strict(checked, {TOPIC_CYCLE: 3000})
    assert checked.counts == lockstep_checked.counts


def test_a_log_with_one_corrupt_message_in_the_middle_fails(lockstep_log, tmp_path):
    """One cycle's JSON bytes damaged (a byte in the middle of it zeroed out of the text):
    the strict check fails there, and tolerating a truncated tail does not excuse it."""
    bad = tmp_path / "corrupt.mcap"

    def damage(topic: str, i: int, data: bytes) -> bytes | None:
        if topic == TOPIC_CYCLE and i == MIDDLE:
            mid = len(data) // 2
            return data[:mid] + b"\xff\x00" + data[mid + 2 :]
        return None

    assert _copy_with(lockstep_log, bad, damage) == 1
    for allow in (False, True):
        with pytest.raises(AssertionError, match=rf"{TOPIC_CYCLE} #{MIDDLE}: not JSON"):
            validate(bad, allow_truncated_tail=allow)


def test_a_log_with_one_schema_invalid_message_in_the_middle_fails(lockstep_log, tmp_path):
    """Valid JSON, but a cycle whose u is a string and whose required cycle number is gone."""
    bad = tmp_path / "invalid.mcap"

    def damage(topic: str, i: int, data: bytes) -> bytes | None:
        if topic == TOPIC_CYCLE and i == MIDDLE:
            msg = json.loads(data)
            msg["u"] = "oops"
            del msg["cycle"]
            return json.dumps(msg).encode()
        return None

    assert _copy_with(lockstep_log, bad, damage) == 1
    checked = validate(bad)
    assert len(checked.errors) == 2 and all(e.startswith(f"{TOPIC_CYCLE} #{MIDDLE}: ") for e in checked.errors)
    assert checked.counts[TOPIC_CYCLE] == 3000  # read on to the end, past the bad one
    with pytest.raises(AssertionError, match=r"2 of \d+ invalid"):
        _assert_strict(checked, {TOPIC_CYCLE: 3000})


def test_a_message_on_an_unknown_channel_fails(tmp_path):
    """A message whose channel was never written: mcap's writer lets it through, the check not."""
    bad = tmp_path / "unknown-channel.mcap"
    with open(bad, "wb") as fh:
        writer = Writer(fh)
        writer.start()
        schema = writer.register_schema("hil.Event", "jsonschema", json.dumps(FOXGLOVE_LOG_SCHEMA).encode())
        channel = writer.register_channel(TOPIC_EVENTS, "json", schema)
        writer.add_message(channel, 0, b"{}", 0)
        writer.add_message(channel + 7, 1, b"{}", 1)
        writer.finish()
    with pytest.raises(AssertionError, match="message on channel 8, never written"):
        validate(bad)


@pytest.mark.parametrize("fraction", [0.3, 0.999])
def test_a_truncated_tail_is_tolerated_only_when_asked(lockstep_log, tmp_path, fraction):
    """The file cut short: strict fails, ``allow_truncated_tail`` reads what is there."""
    cut = tmp_path / "cut.mcap"
    data = lockstep_log.read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(AssertionError, match="ends before its footer"):
        validate(cut)
    checked = validate(cut, allow_truncated_tail=True)
    assert checked.truncated and checked.counts[TOPIC_CYCLE] <= 3000
    assert checked.errors == []


def test_damaged_bytes_in_the_middle_of_the_file_fail_even_with_a_truncated_tail_allowed(lockstep_log, tmp_path):
    """8 bytes inverted in the middle of the middle chunk of the raw file: damage, not a tail."""
    ends = []  # the byte after each chunk record
    with open(lockstep_log, "rb") as fh:
        for record in StreamReader(fh, emit_chunks=True).records:
            if isinstance(record, Chunk):
                ends.append((fh.tell(), len(record.data)))
    assert len(ends) > 10
    end, length = ends[len(ends) // 2]
    mid = end - length // 2
    bad = tmp_path / "flipped.mcap"
    data = bytearray(lockstep_log.read_bytes())
    data[mid : mid + 8] = bytes(b ^ 0xFF for b in data[mid : mid + 8])
    bad.write_bytes(bytes(data))
    with pytest.raises(AssertionError, match="damaged"):
        validate(bad, allow_truncated_tail=True)
