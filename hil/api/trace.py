"""A run's cycles as numpy arrays, with time windows and assertions that read like the spec.

``RunTrace`` holds every control cycle (``t``, ``x1`` (= y), ``x2``, ``u``, ``f``,
``fault_estimate``, ``mode``, ...). Its helpers return values that compare like numbers
(``Figure``, a ``float``) or like verdicts (``Check``, true when it holds), and whose
``repr`` names the figure and its window, so that a failing ``assert`` says what was
measured where::

    assert run.max_abs("y", 8, 10) <= 0.05
    assert run.settles(within=1.5, band=0.05, after=10.0)
    assert run.never("SAFE")
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.errors import UserError

EPS = 1e-9  # absorbs k*Ts rounding at window edges (as hil.log.windows)
#: The float columns of a trace; ``mode`` (str) and ``stepped`` (bool) come besides.
FLOAT_COLUMNS = ("t", "x1", "x2", "u", "f", "fault_estimate", "fhat", "s", "u1", "u2", "lateness", "state_age")
#: Names the helpers take besides the columns: ``y`` is the output x1.
ALIASES = {"y": "x1"}


def _window(start: float | None, end: float | None) -> str:
    a = "0" if start is None else f"{start:g}"
    b = "end" if end is None else f"{end:g}"
    return f"[{a}, {b}) s"


class Figure(float):
    """A number measured on a run, e.g. ``max_abs(y) over [8, 10) s = 0.0123``.

    It is a ``float`` (compare it, do arithmetic with it); ``name`` and ``window`` say what
    it is, and its ``repr`` says both.
    """

    name: str
    window: str
    unit: str

    def __new__(cls, value: float, name: str, window: str, unit: str = "") -> Figure:
        self = super().__new__(cls, value)
        self.name, self.window, self.unit = name, window, unit
        return self

    def __repr__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} over {self.window} = {float(self):.6g}{unit}"

    __str__ = __repr__


@dataclass(frozen=True)
class Check:
    """A verdict on a run (true when it holds), e.g. ``never(SAFE) over [0, end) s``.

    :ivar name: what was checked, with its parameters
    :ivar window: the time window, ``[start, end) s``
    :ivar holds: whether it holds
    :ivar detail: what was measured (when it first failed, how long it took, ...)
    :ivar value: the number behind it (a settling time in s, a count), nan when there is none
    """

    name: str
    window: str
    holds: bool
    detail: str
    value: float = math.nan

    def __bool__(self) -> bool:
        return self.holds

    def __repr__(self) -> str:
        return f"{self.name} over {self.window}: {'holds' if self.holds else 'FAILS'}, {self.detail}"

    __str__ = __repr__


class RunTrace:
    """Every cycle of a run (or every sample of a simulation) as numpy arrays.

    Columns: ``t``, ``x1`` (also ``y``), ``x2``, ``u``, ``f`` (the true fault), ``fault_estimate``,
    ``fhat``, ``s``, ``u1``, ``u2``, ``lateness``, ``state_age`` (float; nan where a cycle had
    none), ``mode`` (str: INIT/RUN/SAFE), ``stepped`` (bool: the cycle used a fresh state).
    Figures of the output (``max_abs``, ``rms``, ``settles``) use the cycles that used a state,
    as the criteria do.
    """

    def __init__(self, columns: Mapping[str, np.ndarray], label: str = "", log: str | None = None):
        self.columns = dict(columns)
        self.label = label
        self.log = log

    @classmethod
    def from_records(cls, records: Iterable[Mapping[str, Any]], label: str = "", log: str | None = None) -> RunTrace:
        """From cycle records (``hil.trace.cycle_record``: a run's, or a log's ``/hil/cycle``)."""
        records = list(records)
        nan = math.nan
        cols: dict[str, np.ndarray] = {
            c: np.array([nan if r.get(c) is None else float(r[c]) for r in records], dtype=float)
            for c in FLOAT_COLUMNS
        }
        cols["mode"] = np.array([str(r.get("mode", "")) for r in records], dtype=object)
        cols["stepped"] = np.array([bool(r.get("stepped", True)) for r in records], dtype=bool)
        return cls(cols, label, log)

    @classmethod
    def from_trace(cls, trace: Any, log: str | None = None) -> RunTrace:
        """From a ``hil.trace.Trace`` (a simulation: every sample used a state, mode RUN)."""
        n = len(trace)
        cols = {c: np.asarray(trace[c], dtype=float) for c in FLOAT_COLUMNS if c in trace.data}
        for c in FLOAT_COLUMNS:
            cols.setdefault(c, np.full(n, math.nan))
        if "x1_true" in trace.data:  # realism: the criteria judge the true plant, so do these
            cols["x1"], cols["x2"] = np.asarray(trace["x1_true"]), np.asarray(trace["x2_true"])
        cols["mode"] = np.array(["RUN"] * n, dtype=object)
        cols["stepped"] = np.ones(n, dtype=bool)
        return cls(cols, trace.label, log)

    def __len__(self) -> int:
        return len(self.columns["t"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[ALIASES.get(name, name)]

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("columns", {})
        key = ALIASES.get(name, name)
        if key in cols:
            return cols[key]
        raise AttributeError(name)

    def __repr__(self) -> str:
        end = f"{self.t[-1]:g} s" if len(self) else "empty"
        return f"RunTrace({self.label!r}, {len(self)} cycles, to {end})"

    # -- windows -----------------------------------------------------------------------

    def mask(self, start: float | None = None, end: float | None = None) -> np.ndarray:
        """Boolean mask of the cycles with ``start <= t < end`` (None: unbounded)."""
        t = self.columns["t"]
        lo = -math.inf if start is None else start - EPS
        hi = math.inf if end is None else end - EPS
        return (t >= lo) & (t < hi)

    def window(self, start: float | None = None, end: float | None = None) -> RunTrace:
        """The cycles of ``[start, end)`` as a trace of their own."""
        m = self.mask(start, end)
        return RunTrace({k: v[m] for k, v in self.columns.items()}, self.label, self.log)

    def _values(self, name: str, start: float | None, end: float | None) -> np.ndarray:
        key = ALIASES.get(name, name)
        if key not in self.columns or key in ("mode", "stepped"):
            known = ", ".join(["y", *(c for c in FLOAT_COLUMNS)])
            raise UserError(f"no column '{name}' in the trace; expected one of {known}")
        m = self.mask(start, end)
        if key in ("x1", "x2", "u", "f", "fault_estimate", "fhat", "s", "u1", "u2"):
            m &= self.columns["stepped"]
        v = self.columns[key][m]
        return v[np.isfinite(v)]

    # -- figures -----------------------------------------------------------------------

    def max_abs(self, name: str = "y", start: float | None = None, end: float | None = None) -> Figure:
        """max |name| over ``[start, end)`` (nan: no samples there)."""
        v = self._values(name, start, end)
        return Figure(float(np.max(np.abs(v))) if v.size else math.nan, f"max_abs({name})", _window(start, end))

    def rms(self, name: str = "y", start: float | None = None, end: float | None = None) -> Figure:
        """The RMS of ``name`` over ``[start, end)``."""
        v = self._values(name, start, end)
        return Figure(float(np.sqrt(np.mean(v * v))) if v.size else math.nan, f"rms({name})", _window(start, end))

    def time_in(self, mode: str, start: float | None = None, end: float | None = None) -> Figure:
        """Seconds spent in ``mode`` (INIT, RUN, SAFE) over ``[start, end)``: its cycles x Ts."""
        m = self.mask(start, end)
        n = int(np.count_nonzero(self.columns["mode"][m] == mode))
        return Figure(n * self._ts(), f"time_in({mode})", _window(start, end), "s")

    def _ts(self) -> float:
        t = self.columns["t"]
        return float(np.median(np.diff(t))) if len(t) > 1 else 0.0

    # -- checks ------------------------------------------------------------------------

    def never(self, mode: str, start: float | None = None, end: float | None = None) -> Check:
        """Holds when no cycle of ``[start, end)`` was in ``mode``."""
        m = self.mask(start, end)
        hits = np.flatnonzero(self.columns["mode"][m] == mode)
        if not hits.size:
            return Check(f"never({mode})", _window(start, end), True, f"no cycle in {mode}", 0.0)
        t = self.columns["t"][m]
        detail = f"{hits.size} cycle(s) in {mode}, the first at t = {t[hits[0]]:g} s"
        return Check(f"never({mode})", _window(start, end), False, detail, float(hits.size))

    def settles(
        self, within: float, band: float, after: float = 0.0, name: str = "y", end: float | None = None
    ) -> Check:
        """Holds when |name| enters ``band`` no later than ``within`` s after ``after`` and
        stays inside it to ``end`` (default: the end of the run).

        ``value`` is the settling time: from ``after`` to the first sample from which every
        sample is inside the band (nan when it never settles).
        """
        label = f"settles(|{name}| <= {band:g} within {within:g} s after {after:g} s)"
        win = _window(after, end)
        m = self.mask(after, end) & self.columns["stepped"]
        t = self.columns["t"][m]
        v = self[name][m]
        ok = np.isfinite(v)
        t, v = t[ok], v[ok]
        if not t.size:
            return Check(label, win, False, "no samples in the window")
        outside = np.flatnonzero(np.abs(v) > band)
        if not outside.size:
            settle = 0.0
        elif outside[-1] == t.size - 1:
            worst = float(np.max(np.abs(v[outside])))
            return Check(label, win, False, f"never settles: still outside at the end (max |{name}| {worst:.4g})")
        else:
            settle = float(t[outside[-1] + 1] - after)
        holds = settle <= within + EPS
        return Check(label, win, holds, f"settled after {settle:.4g} s", settle)

    def below(self, name: str, limit: float, start: float | None = None, end: float | None = None) -> Check:
        """Holds when |name| <= ``limit`` on every sample of ``[start, end)``."""
        fig = self.max_abs(name, start, end)
        return Check(f"|{name}| <= {limit:g}", fig.window, bool(fig <= limit), f"max |{name}| = {float(fig):.4g}", float(fig))


__all__ = ["Check", "Figure", "RunTrace"]
