"""Export a read-back log: cycles to CSV, raw CAN frames to Vector ASC, BLF or candump log.

Frames go through python-can's own writers, in recorded order, rejected frames included,
so CANoe, CANalyzer, SavvyCAN or ``canplayer`` can replay or inspect exactly what the
bridge saw and sent.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Final

import can

from hil.errors import UserError
from hil.logfile import LogContents
from hil.recorder import CYCLE_FIELDS

__all__ = ["CHANNEL", "FORMATS", "export_log"]

FORMATS: Final = {
    "csv": "cycle records, one row per cycle",
    "asc": "raw frames, Vector ASC",
    "blf": "raw frames, Vector BLF",
    "log": "raw frames, can-utils candump log",
}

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


def _messages(contents: LogContents) -> list[can.Message]:
    msgs = []
    for i, fr in enumerate(contents.frames):
        try:
            data = bytes.fromhex(fr["data"])
            msg = can.Message(
                timestamp=float(fr["timestamp"]),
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


def export_log(contents: LogContents, fmt: str, out: str | Path) -> Path:
    """Write ``contents`` to ``out`` in format ``fmt`` (a key of ``FORMATS``); return the path.

    ``csv`` writes the cycle records (header row, every field; null is an empty cell,
    floats in full precision). ``asc``, ``blf`` and ``log`` write every recorded frame.
    """
    if fmt not in FORMATS:
        raise UserError(f"unknown export format {fmt!r}; choose one of: {', '.join(FORMATS)}")
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if fmt == "csv":
            _write_csv(contents, out)
            return out
        msgs = _messages(contents)
        writer_cls = {"asc": can.ASCWriter, "blf": can.BLFWriter, "log": can.CanutilsLogWriter}[fmt]
        with writer_cls(out) as writer:
            for msg in msgs:
                writer.on_message_received(msg)
    except OSError as exc:
        raise UserError(f"cannot write {out}: {exc.strerror or exc}") from None
    return out
