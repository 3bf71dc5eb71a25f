"""The log of a MAVLink run: exported as a tlog that pymavlink's own ``mavlogdump.py`` reads
with the same packets the MCAP's ``/mavlink/frames`` holds, replayed bit for bit, reported
with MAVLink packet statistics.

The run is a short lockstep one over UDP on 127.0.0.1, inside ``tests/netns.sh``'s private
loopback (the guard refuses it elsewhere)."""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import struct
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from hil.cli import main
from hil.diagnose.export import FRAMING_REJECTS, export_log, tlog_packets
from hil.log.reader import LogContents, read_log
from hil.log.recorder import Recorder
from tests.conftest import CONFIGS
from tests.netns_guard import require_private_netns
from tests.test_recorder import make_frame

SEC52 = CONFIGS / "paper_sec5_2.toml"
PORT = 14581  # tests/test_mavlink.py uses 14571-14578


@pytest.fixture(scope="module")
def mav_log(tmp_path_factory) -> Path:
    require_private_netns()
    path = tmp_path_factory.mktemp("mavlog") / "run.mcap"
    argv = ["run", str(SEC52), "--bus", f"mavlink:udpin:127.0.0.1:{PORT}", "--lockstep", "--duration", "2",
            "--no-gcs", "--allow-skip", "--log", str(path)]  # fmt: skip
    assert main(argv) == 0
    return path


@pytest.fixture(scope="module")
def contents(mav_log) -> LogContents:
    log = read_log(mav_log)
    assert log.complete and log.warning is None and log.frames == [] and len(log.cycles) == 200
    return log


def _split_tlog(data: bytes) -> list[tuple[int, bytes]]:
    """(timestamp, packet) pairs of a tlog, cut by the MAVLink 2 header's own payload length:
    the file's layout checked without pymavlink."""
    out, pos = [], 0
    while pos < len(data):
        (usec,) = struct.unpack_from(">Q", data, pos)
        assert data[pos + 8] == 0xFD, f"no MAVLink 2 packet at byte {pos + 8}"
        size = 12 + data[pos + 9] + (13 if data[pos + 10] & 0x01 else 0)
        out.append((usec, data[pos + 8 : pos + 8 + size]))
        pos += 8 + size
    assert pos == len(data)
    return out


def test_mavlogdump_reads_the_exported_tlog_with_the_mcaps_per_type_counts(
    mav_log, contents, tmp_path, capsys
):
    out = tmp_path / "run.tlog"
    assert main(["export", str(mav_log), "--format", "tlog", "-o", str(out)]) == 0
    records = contents.mavlink
    assert capsys.readouterr().out.strip() == f"wrote {out} ({len(records)} MAVLink packets)"
    assert not any(r.get("reject") in FRAMING_REJECTS for r in records)  # a clean loop: every record a packet
    expected = Counter(r["name"] for r in records)
    assert expected["HIL_STATE_QUATERNION"] >= 200 and expected["HIL_ACTUATOR_CONTROLS"] >= 200
    assert expected["NAMED_VALUE_FLOAT"] >= 600 and expected["HEARTBEAT"] >= 2

    # the layout, by hand: big-endian microsecond stamps and the raw bytes, in recorded order
    pairs = _split_tlog(out.read_bytes())
    assert [p.hex() for _, p in pairs] == [r["data"] for r in records]
    assert [t for t, _ in pairs] == [round(r["wall_time"] * 1e6) for r in records]

    # pymavlink's own reader, as a user would run it
    tool = shutil.which("mavlogdump.py")
    assert tool is not None, "pymavlink's mavlogdump.py is not on PATH"
    dump = subprocess.run(
        [tool, "--format", "json", str(out)],
        capture_output=True, text=True, timeout=120, env={**os.environ, "MAVLINK20": "1"},
    )  # fmt: skip
    assert dump.returncode == 0, dump.stderr
    lines = [json.loads(line) for line in dump.stdout.splitlines() if line.strip()]
    got = Counter(m["meta"]["type"] for m in lines)
    assert got == expected  # no BAD_DATA, nothing lost, nothing extra
    assert [m["meta"]["type"] for m in lines] == [r["name"] for r in records]
    stamps = [m["meta"]["timestamp"] for m in lines]
    assert max(abs(a - r["wall_time"]) for a, r in zip(stamps, records)) < 2e-6
    states = [m["data"] for m in lines if m["meta"]["type"] == "HIL_STATE_QUATERNION"]
    assert states[0]["time_usec"] == 0 and states[-1]["time_usec"] == 199 * 10_000  # k Ts, Ts = 10 ms


def test_replay_of_a_mavlink_run_is_bit_identical_with_a_count(mav_log, capsys):
    assert main(["replay", str(mav_log)]) == 0
    line = capsys.readouterr().out.strip()
    m = re.fullmatch(r"(\d+)/(\d+) commands byte-identical, modes identical \((\d+) cycles, .*\)", line)
    assert m is not None, line
    assert int(m.group(1)) == int(m.group(2)) and int(m.group(3)) == 200


def test_report_of_a_mavlink_run_counts_its_mavlink_packets(mav_log, contents, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(mav_log), "-o", str(out)]) == 0
    for name in ("fig3.png", "lateness.png", "modes.png", "metrics.md", "metrics.json"):
        assert (out / name).stat().st_size > 0
    [data] = json.loads((out / "metrics.json").read_text())
    records = contents.mavlink
    rx = [r for r in records if r["direction"] == "rx"]
    frames = data["frames"]
    assert frames["transport"] == "mavlink"
    assert frames["received"] == len(rx) == contents.summary["frames"]["received"]
    assert frames["sent"] == len(records) - len(rx) == contents.summary["frames"]["sent"]
    assert frames["rejected"] == dict(Counter(r["reject"] for r in rx if r.get("reject")))
    assert frames["accepted"] == sum(1 for r in rx if r.get("reject") is None)
    names = Counter((r["name"], r["direction"]) for r in records)
    assert frames["messages"]["HIL_STATE_QUATERNION"]["rx"] == names[("HIL_STATE_QUATERNION", "rx")] >= 200
    assert frames["messages"]["HIL_ACTUATOR_CONTROLS"] == {"tx": names[("HIL_ACTUATOR_CONTROLS", "tx")]}
    assert data["timing"]["cycles"] == 200
    md = (out / "metrics.md").read_text()
    assert f"MAVLink packets: received {len(rx)}, sent {frames['sent']}" in md
    assert "| HIL_STATE_QUATERNION |" in md


def _packet(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    return msg.pack(mav)


def _record(raw: bytes, direction: str, reject: str | None, t: float) -> dict:
    msgid = int.from_bytes(raw[7:10], "little") if len(raw) >= 10 and raw[0] == 0xFD else None
    cls = mavlink.mavlink_map.get(msgid) if msgid is not None else None
    return {
        "timestamp": t, "msgid": msgid, "name": cls.msgname if cls else "", "sysid": raw[5] if cls else None,
        "compid": raw[6] if cls else None, "data": raw.hex(), "direction": direction, "kind": None,
        "reject": reject,
    }  # fmt: skip


def test_tlog_keeps_refused_packets_and_leaves_out_bytes_that_are_no_packet(tmp_path, capsys):
    mine, other = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 42, 1)
    beat = _packet(mine, mine.heartbeat_encode(18, 8, 0, 0, 3))
    stranger = _packet(other, other.heartbeat_encode(6, 8, 0, 0, 4))
    bad = bytearray(_packet(mine, mine.named_value_float_encode(0, b"fhat", 1.5)))
    bad[-1] ^= 0xFF
    t0 = time.time()
    recs = [
        _record(beat, "tx", None, t0),
        _record(b"\x00\x13\x37", "rx", "garbage", t0 + 0.001),
        _record(stranger, "rx", "other_system", t0 + 0.002),  # a packet, refused: kept
        _record(bytes(bad), "rx", "bad_crc", t0 + 0.003),
        _record(beat[:7], "rx", "truncated", t0 + 0.004),
        _record(beat, "rx", None, t0 + 0.005),
    ]
    path = tmp_path / "mixed.mcap"
    with Recorder(path) as rec:
        for r in recs:
            rec.frame(r)
    out = tmp_path / "mixed.tlog"
    assert main(["export", str(path), "--format", "tlog", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out} (3 MAVLink packets; 3 framing rejects left out)"
    pairs = _split_tlog(out.read_bytes())
    assert [p for _, p in pairs] == [beat, stranger, beat]
    assert [t for t, _ in pairs] == [round(t * 1e6) for t in (t0, t0 + 0.002, t0 + 0.005)]
    assert tlog_packets(read_log(path)) == pairs


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    return err[0]


def test_export_of_packets_a_log_does_not_hold_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    rng = random.Random(3)
    can_log, mav_only = tmp_path / "can.mcap", tmp_path / "mav.mcap"
    with Recorder(can_log) as rec:
        for i in range(5):
            rec.frame(make_frame(rng, i))
    mav = mavlink.MAVLink(None, 1, 1)
    with Recorder(mav_only) as rec:
        rec.frame(_record(_packet(mav, mav.heartbeat_encode(18, 8, 0, 0, 3)), "rx", None, time.time()))
    out = tmp_path / "x.out"

    assert main(["export", str(can_log), "--format", "tlog", "-o", str(out)]) == 2
    msg = _one_line_error(capsys)
    assert f"log {can_log} has no MAVLink packets" in msg and "5 CAN frames" in msg
    for fmt in ("asc", "blf", "log"):
        assert main(["export", str(mav_only), "--format", fmt, "-o", str(out)]) == 2
        msg = _one_line_error(capsys)
        assert f"log {mav_only} has no CAN frames" in msg and "--format tlog" in msg
    assert not out.exists()

    garbage_only = tmp_path / "garbage.mcap"
    with Recorder(garbage_only) as rec:
        rec.frame(_record(b"\x01\x02\x03", "rx", "garbage", time.time()))
    assert main(["export", str(garbage_only), "--format", "tlog", "-o", str(out)]) == 2
    assert f"log {garbage_only} has no MAVLink packets (only 1 receive rejects" in _one_line_error(capsys)
    assert not out.exists()
    with pytest.raises(Exception, match="has no MAVLink packets"):
        export_log(read_log(garbage_only), "tlog", out)


def test_export_help_lists_tlog_and_says_which_packets(capsys):
    with pytest.raises(SystemExit) as done:
        main(["export", "--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "tlog" in text and "{csv,asc,blf,log,tlog}" in text
    assert "garbage, truncated, bad_crc" in text and "refused ones included" in text
