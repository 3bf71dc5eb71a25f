"""Export a read-back log: cycles to CSV, raw CAN frames to Vector ASC, BLF or candump log,
raw MAVLink packets to a telemetry log (tlog).

Frames go through python-can's own writers, in recorded order, rejected frames included,
so CANoe, CANalyzer, SavvyCAN or ``canplayer`` can replay or inspect exactly what the
bridge saw and sent.

A tlog is what QGroundControl and MAVProxy write and what pymavlink's ``mavlogdump.py``,
MAVExplorer or Mission Planner read: for each packet an 8-byte big-endian unsigned UNIX
timestamp in microseconds, then the packet's bytes, nothing else. The timestamp is the
record's wall-clock ``timestamp`` (when the bridge read or wrote the packet). Written, in
recorded order: every packet sent, and every packet received that was a MAVLink packet,
accepted or not -- a packet refused for its signature, its sender or its values is still
a packet a ground station or analysis tool can decode, and it is what the bridge saw. Left
out: the receive rejects that are no packet at all (``FRAMING_REJECTS``: stray bytes, a
packet cut short, a failed checksum). A tlog has no way to mark them, and a reader would
either stumble over them or resynchronise past the next genuine packet.
"""

from __future__ import annotations

import csv
import struct
from pathlib import Path
from typing import Any, Final

import can

from hil.errors import UserError
from hil.log.reader import LogContents
from hil.log.recorder import CYCLE_FIELDS

__all__ = ["CHANNEL", "FORMATS", "FRAMING_REJECTS", "export_log", "tlog_packets"]

FORMATS: Final = {
    "csv": "cycle records, one row per cycle",
    "asc": "raw frames, Vector ASC",
    "blf": "raw frames, Vector BLF",
    "log": "raw frames, can-utils candump log",
    "tlog": "raw MAVLink packets, telemetry log (QGroundControl, MAVProxy, mavlogdump.py)",
}

CAN_FORMATS: Final = frozenset({"asc", "blf", "log"})

FRAMING_REJECTS: Final = frozenset({"garbage", "truncated", "bad_crc"})
"""``/mavlink/frames`` receive rejects that are bytes, not a packet: left out of a tlog."""

_TLOG_TIME: Final = struct.Struct(">Q")

CHANNEL: Final = "can0"
"""Channel name given to every exported frame (ASC/BLF number it 1)."""


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)  # full precision, round-trips
    return v


def _write_csv(contents: LogContents, out: Path) -> None:
    columns = list(CYCLE_FIELDS)
    for rec in contents.cycles:  # keys a newer writer added go after the known ones
        for key in rec:
            if key not in CYCLE_FIELDS and key not in columns:
                columns.append(key)
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for rec in contents.cycles:
            w.writerow([_cell(rec.get(c)) for c in columns])


def _simulated(contents: LogContents) -> bool:
    meta = contents.metadata
    return meta.get("run_kind") == "sim" or meta.get("bus", "").startswith("none (simulation)")


def _frame_time(contents: LogContents, fr: dict) -> float:
    """A frame's time stamp for the export: its wall-clock time (``wall_time``), as on the bus;
    a simulation's frames, which never were on one, carry their run time ``t`` instead."""
    if _simulated(contents) and "t" in fr:
        return float(fr["t"])
    return float(fr["wall_time"])


def _messages(contents: LogContents) -> list[can.Message]:
    msgs = []
    for i, fr in enumerate(contents.frames):
        try:
            data = bytes.fromhex(fr["data"])
            msg = can.Message(
                timestamp=_frame_time(contents, fr),
                arbitration_id=int(fr["id"]),
                is_extended_id=False,
                dlc=int(fr["dlc"]),
                data=data,
                is_fd=len(data) > 8,
                is_rx=fr.get("direction") == "rx",
                channel=CHANNEL,
                check=False,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"log {contents.path}: frame record {i} is malformed ({exc!r}): {fr!r}") from None
        msgs.append(msg)
    return msgs


def _no_frames(contents: LogContents, fmt: str) -> UserError:
    """The one-line refusal to export packets a log does not hold, naming what it does hold."""
    if fmt == "tlog":
        what = "no MAVLink packets"
        if contents.mavlink:
            what += f" (only {len(contents.mavlink)} receive rejects that are no packet: garbage, truncated, bad_crc)"
        elif contents.frames:
            what += f" (it holds {len(contents.frames)} CAN frames: --format asc, blf or log)"
    else:
        what = "no CAN frames"
        if contents.mavlink:
            what += f" (it holds {len(contents.mavlink)} MAVLink packets: --format tlog)"
    return UserError(f"log {contents.path} has {what}")


def tlog_packets(contents: LogContents) -> list[tuple[int, bytes]]:
    """(microsecond UNIX timestamp, raw packet) of each ``/mavlink/frames`` record a tlog holds,
    in recorded order: all but the receive rejects in ``FRAMING_REJECTS`` (see the module)."""
    out = []
    for i, fr in enumerate(contents.mavlink):
        if fr.get("direction") == "rx" and fr.get("reject") in FRAMING_REJECTS:
            continue
        try:
            usec = round(_frame_time(contents, fr) * 1e6)
            raw = bytes.fromhex(fr["data"])
            _TLOG_TIME.pack(usec)  # a negative or absurd time is a malformed record
        except (KeyError, TypeError, ValueError, OverflowError, struct.error) as exc:
            raise UserError(
                f"log {contents.path}: MAVLink record {i} is malformed ({exc!r}): {fr!r}"
            ) from None
        if raw:
            out.append((usec, raw))
    return out


def _write_tlog(packets: list[tuple[int, bytes]], out: Path) -> None:
    with open(out, "wb") as fh:
        for usec, raw in packets:
            fh.write(_TLOG_TIME.pack(usec))
            fh.write(raw)


def export_log(contents: LogContents, fmt: str, out: str | Path) -> Path:
    """Write ``contents`` to ``out`` in format ``fmt`` (a key of ``FORMATS``); return the path.

    ``csv`` writes the cycle records (header row, every field; null is an empty cell,
    floats in full precision). ``asc``, ``blf`` and ``log`` write every recorded CAN frame;
    ``tlog`` the MAVLink packets (``tlog_packets``). A log without what the format holds is
    a ``UserError`` before anything is written: an empty file would pass for a quiet bus.
    """
    if fmt not in FORMATS:
        raise UserError(f"unknown export format {fmt!r}; choose one of: {', '.join(FORMATS)}")
    out = Path(out)
    packets = tlog_packets(contents) if fmt == "tlog" else []
    if (fmt == "tlog" and not packets) or (fmt in CAN_FORMATS and not contents.frames):
        raise _no_frames(contents, fmt)
    msgs = _messages(contents) if fmt in CAN_FORMATS else []
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if fmt == "csv":
            _write_csv(contents, out)
            return out
        if fmt == "tlog":
            _write_tlog(packets, out)
            return out
        writer_cls = {"asc": can.ASCWriter, "blf": can.BLFWriter, "log": can.CanutilsLogWriter}[fmt]
        with writer_cls(out) as writer:
            for msg in msgs:
                writer.on_message_received(msg)
    except OSError as exc:
        raise UserError(f"cannot write {out}: {exc.strerror or exc}") from None
    return out
