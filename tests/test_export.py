"""Exporting a log: raw frames to ASC/BLF/candump via python-can, cycles to CSV."""

from __future__ import annotations

import csv
import random

import can
import pytest

from hil.diagnose.export import FORMATS, export_log
from hil.errors import UserError
from hil.log.reader import LogContents, read_log
from hil.log.recorder import CYCLE_FIELDS, Recorder
from tests.test_recorder import make_cycle, make_frame


@pytest.fixture(scope="module")
def contents(tmp_path_factory) -> LogContents:
    rng = random.Random(5)
    path = tmp_path_factory.mktemp("exp") / "run.mcap"
    frames = [make_frame(rng, i) for i in range(400)]
    frames[7]["data"] = "0102"  # a short (rejected) frame
    frames[7]["dlc"] = 2
    frames[7]["reject"] = "wrong_length"
    with Recorder(path) as rec:
        for i in range(100):
            rec.cycle(make_cycle(rng, i))
            for f in frames[4 * i : 4 * i + 4]:
                rec.frame(f)
    log = read_log(path)
    assert log.complete and len(log.frames) == 400 and len(log.cycles) == 100
    return log


def _expected(contents):
    return [(f["id"], bytes.fromhex(f["data"]), f["direction"] == "rx") for f in contents.frames]


def _got(msgs):
    return [(m.arbitration_id, bytes(m.data), m.is_rx) for m in msgs]


@pytest.mark.parametrize(
    ("fmt", "reader"),
    [("asc", can.ASCReader), ("blf", can.BLFReader), ("log", can.CanutilsLogReader)],
)
def test_frames_read_back_by_python_can_with_same_ids_data_direction_and_order(
    contents, tmp_path, fmt, reader
):
    out = export_log(contents, fmt, tmp_path / "sub" / f"frames.{fmt}")
    assert out == tmp_path / "sub" / f"frames.{fmt}" and out.stat().st_size > 0
    msgs = list(reader(out))
    assert len(msgs) == 400
    assert _got(msgs) == _expected(contents)
    assert all(not m.is_extended_id for m in msgs)
    assert sum(not m.is_rx for m in msgs) == 100  # every 4th frame was sent by the bridge
    # timestamps: ASC stores them relative to the first frame, the others absolute
    t0 = contents.frames[0]["wall_time"]
    offset = t0 if fmt == "asc" else 0.0
    for m, f in zip(msgs, contents.frames, strict=True):
        assert m.timestamp + offset == pytest.approx(f["wall_time"], abs=2e-5)
    # the generic reader picks the same frames by suffix
    assert _got(can.LogReader(out)) == _expected(contents)


def test_csv_has_a_header_and_one_row_per_cycle_with_every_field(contents, tmp_path):
    out = export_log(contents, "csv", tmp_path / "cycles.csv")
    rows = list(csv.reader(out.open()))
    assert rows[0] == list(CYCLE_FIELDS) and len(rows[0]) == 25
    assert len(rows) == 1 + 100
    for row, rec in zip(rows[1:], contents.cycles, strict=True):
        cells = dict(zip(rows[0], row))
        assert int(cells["cycle"]) == rec["cycle"] and cells["mode"] == rec["mode"]
        for key in ("t", "u", "u1", "u2", "s", "fhat", "fault_estimate", "x1"):
            if rec.get(key) is None:  # absent: no value
                assert cells[key] == ""
            else:
                assert float(cells[key]) == rec[key]  # full precision
        assert cells["stepped"] == str(rec["stepped"])


def test_unknown_format_is_one_line_user_error_listing_formats(contents, tmp_path):
    with pytest.raises(UserError) as err:
        export_log(contents, "pcap", tmp_path / "x.pcap")
    msg = str(err.value)
    assert "\n" not in msg and "'pcap'" in msg
    assert all(f in msg for f in FORMATS) and set(FORMATS) == {"csv", "asc", "blf", "log", "tlog"}
