"""A run's samples as columns: what simulations, HIL runs and logs all produce."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Column order of every trace and of the CSV export.
COLUMNS = ("t", "f", "x1", "x2", "u", "s", "fhat", "fault_estimate", "u1", "u2")
#: Added by a simulation with ``[plant.realism]`` (hil.sim.realism), where x1, x2 are the noisy,
#: delayed measurement the controller got: the true plant state and the command the
#: actuator applied (after its rate limit and saturation). Criteria judge the true state.
REALISM_COLUMNS = ("x1_true", "x2_true", "u_applied")


def cycle_record(
    *,
    cycle: int,
    t: float,
    plant_step: int | None,
    deadline: float,
    wake: float,
    compute: float,
    state_age: float | None,
    x1: float | None,
    x2: float | None,
    f: float | None,
    u: float,
    diagnostics: Any,
    mode: str,
    stepped: bool,
    adapt: bool,
    restart: bool,
    command_fault: bool = False,
    periods: int | None = None,
) -> dict[str, Any]:
    """One control cycle as logged (``/hil/cycle``) and replayed; the one place its layout is made.

    ``periods``: the plant periods the firmware's differences spanned (``step(...,
    periods)``), None when no state was used."""
    d = diagnostics
    return {
        "cycle": cycle, "t": t, "plant_step": plant_step, "deadline": deadline, "wake": wake,
        "lateness": wake - deadline, "compute": compute, "state_age": state_age, "x1": x1, "x2": x2,
        "f": f, "u": u, "u1": d.u1, "u2": d.u2, "s": d.s, "fhat": d.fhat,
        "fault_estimate": d.fault_estimate, "mode": mode, "stepped": stepped, "adapt": adapt,
        "restart": restart, "command_fault": command_fault, "periods": periods,
    }  # fmt: skip


@dataclass
class Trace:
    """Equal-length float arrays, one per column in ``COLUMNS``, plus a label for plots."""

    label: str
    data: Mapping[str, np.ndarray]
    meta: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.data.values()}
        if len(lengths) > 1:
            raise ValueError(f"trace columns differ in length: {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.data["t"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @classmethod
    def from_rows(cls, label: str, rows: Iterable[tuple[float, ...]], meta: dict | None = None) -> Trace:
        arr = np.asarray(list(rows), dtype=float).reshape(-1, len(COLUMNS))
        return cls(label, {name: arr[:, i].copy() for i, name in enumerate(COLUMNS)}, dict(meta or {}))

    @classmethod
    def from_cycle_records(cls, records: Iterable[Mapping[str, object]], label: str) -> Trace:
        """The cycles in which the controller used a state (y = the state it used); None -> nan."""
        nan = float("nan")
        rows = [
            tuple(nan if r.get(c) is None else float(r[c]) for c in COLUMNS)  # type: ignore[arg-type]
            for r in records
            if r.get("stepped", True)
        ]
        return cls.from_rows(label, rows)

    def write_csv(self, path: str | Path) -> None:
        """Every sample, full double precision (repr round-trips exactly); the realism
        columns after the usual ones, when the trace has them."""
        names = COLUMNS + tuple(c for c in REALISM_COLUMNS if c in self.data)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            cols = [self.data[c] for c in names]
            for i in range(len(self)):
                w.writerow([repr(float(c[i])) for c in cols])
