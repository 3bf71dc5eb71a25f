"""The study's results: a journal appended run by run, and the table made from it.

Each finished run is one JSON line in ``DIR/runs.jsonl``, written and flushed as it
arrives, so a killed sweep loses only the runs in flight and a re-run skips every run
already there. The columns are not known in advance (a swept ``run.duration`` changes the
fault phases), so the table (``results.csv``, ``results.parquet``) is rewritten from the
journal at the end, with the union of the columns. ``sweep.json`` records the scenario
and the swept keys: resuming into a directory of another study is refused.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.campaign.runs import HEAD, STATUS, TIMING
from hil.errors import UserError

JOURNAL = "runs.jsonl"
MANIFEST = "sweep.json"
CSV = "results.csv"
PARQUET = "results.parquet"


def scenario_digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def check_manifest(out: Path, manifest: Mapping[str, Any]) -> None:
    """Write ``sweep.json``, or refuse when DIR holds a study of another scenario or keys.

    Rows of another scenario would be skipped as "done" though they measured something
    else; rows of other keys would leave the new key's column empty.
    """
    path = out / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise UserError(f"-o {out}: cannot read {path.name} ({exc}); use another directory") from None
        if old.get("scenario_sha256") != manifest["scenario_sha256"]:
            raise UserError(
                f"-o {out}: holds a study of another scenario ({old.get('config')}, other contents); "
                "use another directory"
            )
        if list(old.get("keys", [])) != list(manifest["keys"]):
            raise UserError(
                f"-o {out}: holds a study of the keys {', '.join(old.get('keys', []))}, not "
                f"{', '.join(manifest['keys'])}; use another directory"
            )
    path.write_text(json.dumps(manifest, indent=2) + "\n")


class Journal:
    """``runs.jsonl``: the rows written so far; one line per run, flushed as it completes."""

    def __init__(self, out: Path):
        self.path = out / JOURNAL
        self.rows: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            self._read()
        self._file = self.path.open("a", encoding="utf-8")

    def _read(self) -> None:
        text = self.path.read_text(encoding="utf-8")
        good = 0
        for line in text.splitlines(keepends=True):
            try:
                row = json.loads(line)
            except ValueError:
                break  # the line being written when the sweep was killed; runs again
            if not line.endswith("\n"):
                break
            self.rows[row["run_id"]] = row
            good += len(line.encode("utf-8"))
        if good != len(text.encode("utf-8")):
            with self.path.open("r+b") as f:  # drop the torn tail, so appends start on a line
                f.truncate(good)

    def __contains__(self, run_id: str) -> bool:
        return run_id in self.rows

    def append(self, row: Mapping[str, Any]) -> None:
        self._file.write(json.dumps(row, allow_nan=True) + "\n")
        self._file.flush()  # in the OS once written: survives a kill of this process
        self.rows[row["run_id"]] = dict(row)

    def close(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()


def ordered_rows(journal: Journal, run_ids: Sequence[str]) -> list[dict[str, Any]]:
    """The study's rows in plan order, then rows of earlier invocations not in this plan."""
    planned = [journal.rows[r] for r in run_ids if r in journal.rows]
    seen = set(run_ids)
    return planned + [row for rid, row in journal.rows.items() if rid not in seen]


def columns(rows: Iterable[Mapping[str, Any]], keys: Sequence[str]) -> list[str]:
    """Run id, seed, the parameters, error and verdict, the metrics (first seen first), timing."""
    fixed = [*HEAD, *keys, *STATUS]
    metrics: dict[str, None] = {}
    for row in rows:
        for c in row:
            if c not in fixed and c not in TIMING:
                metrics[c] = None
    return [*fixed, *metrics, *TIMING]


def _arrow_column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    if all(isinstance(v, str) for v in present):
        return pa.array(values, pa.string())
    return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())


def write_table(out: Path, rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> tuple[Path, Path]:
    """``results.csv`` and ``results.parquet``, one row per run, written atomically.

    CSV floats are written with ``repr`` (Python's shortest exact form), so the CSV holds
    the same numbers as the parquet file; a missing metric (a failed run) is empty / null.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = columns(rows, keys)
    csv_path, pq_path = out / CSV, out / PARQUET
    tmp = csv_path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in rows:
            w.writerow([_csv_cell(row.get(c)) for c in cols])
    tmp.replace(csv_path)
    table = pa.table({c: _arrow_column([row.get(c) for row in rows]) for c in cols})
    tmp = pq_path.with_suffix(".parquet.tmp")
    pq.write_table(table, tmp)
    tmp.replace(pq_path)
    return csv_path, pq_path


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, list | dict):
        return json.dumps(v)
    return str(v)
