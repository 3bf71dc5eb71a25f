"""A run's figures over time windows ``[start, end)``, accumulated batch by batch.

Every figure of the per-phase table and of the criteria (``hil.scenario.config.METRICS``) is kept
as an accumulator of bounded size: maxima, sums of squares and counts (for RMS), the
total variation of u with the last u seen, SAFE-cycle counts, a lateness histogram. The
same code serves a finished trace (one batch: ``WholeRun``) and a run still going
(``CycleWindows``, fed cycle records as they come, a batch at a time): a maximum is the
same bit for bit either way, a sum differs only by the rounding of its order.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from hil.log.stats import Distribution
from hil.trace import Trace

Window = tuple[float | None, float | None]  # (start, end); None: from the first / to the last cycle
EPS = 1e-9  # absorbs k*Ts rounding at window edges


def in_window(t: np.ndarray, start: float | None, end: float | None) -> np.ndarray:
    """Boolean mask of the samples with ``start <= t < end`` (None: unbounded)."""
    lo = -math.inf if start is None else start - EPS
    hi = math.inf if end is None else end - EPS
    return (t >= lo) & (t < hi)


def _max(acc: float, values: np.ndarray) -> float:
    """Running maximum; NaN once any value was NaN, as ``np.max`` of all of them would be."""
    return float(np.maximum(acc, np.max(values))) if values.size else acc


def _cycle_columns(records: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """The columns of every cycle (stepped or not) that the cycle metrics read."""
    nan = math.nan
    return {
        "t": np.array([r["t"] for r in records], dtype=float),
        "safe": np.array([r.get("mode") == "SAFE" for r in records], dtype=bool),
        "lateness": np.array([r["lateness"] for r in records], dtype=float),
        # absent (or null in older logs): no state used
        "state_age": np.array([nan if r.get("state_age") is None else r["state_age"] for r in records], dtype=float),
    }


class WindowFigures:
    """The accumulators of one window; ``value(metric)`` gives a figure (NaN: no samples)."""

    def __init__(self, start: float | None, end: float | None, lateness: bool = True):
        self.start, self.end = start, end
        self.samples = 0  # trace samples (cycles that used a state)
        self.fault_samples = 0  # of those, with a known true fault (a user DBC may carry none)
        self.estimate_samples = 0  # of those, with a fault estimate (a plant's: the controller's status frames)
        self._max_abs_y = -math.inf
        self._sum_y2 = 0.0
        self._max_abs_x2 = -math.inf
        self._max_abs_err = -math.inf
        self._sum_err2 = 0.0
        self._tv_u = 0.0
        self._last_u: float | None = None  # the window's previous sample, for TV across batches
        self.cycles = 0
        self.safe_cycles = 0
        self._max_state_age = -math.inf
        self._ages = 0
        self.lateness: Distribution | None = Distribution() if lateness else None

    def add_samples(self, cols: Mapping[str, np.ndarray]) -> None:
        """Trace samples (``hil.trace.COLUMNS``) in time order."""
        m = in_window(cols["t"], self.start, self.end)
        n = int(np.count_nonzero(m))
        if not n:
            return
        # The true plant state when the trace has it (a simulation with [plant.realism]):
        # criteria judge the plant, not the noisy, delayed measurement the controller got.
        y = cols["x1_true"][m] if "x1_true" in cols else cols["x1"][m]
        x2 = cols["x2_true"][m] if "x2_true" in cols else cols["x2"][m]
        u = cols["u"][m]
        err = cols["fault_estimate"][m] - cols["f"][m]
        self.samples += n
        self.fault_samples += int(np.count_nonzero(np.isfinite(cols["f"][m])))
        self.estimate_samples += int(np.count_nonzero(np.isfinite(cols["fault_estimate"][m])))
        self._max_abs_y = _max(self._max_abs_y, np.abs(y))
        self._sum_y2 += float(np.sum(y * y))
        self._max_abs_x2 = _max(self._max_abs_x2, np.abs(x2))
        self._max_abs_err = _max(self._max_abs_err, np.abs(err))
        self._sum_err2 += float(np.sum(err * err))
        if self._last_u is not None:
            u = np.concatenate(([self._last_u], u))
        self._tv_u += float(np.sum(np.abs(np.diff(u))))
        self._last_u = float(u[-1])

    def add_cycles(self, cols: Mapping[str, np.ndarray]) -> None:
        """Cycle records' columns (``_cycle_columns``), stepped or not."""
        m = in_window(cols["t"], self.start, self.end)
        n = int(np.count_nonzero(m))
        if not n:
            return
        self.cycles += n
        self.safe_cycles += int(np.count_nonzero(cols["safe"][m]))
        ages = cols["state_age"][m]
        ages = ages[~np.isnan(ages)]
        self._ages += ages.size
        self._max_state_age = _max(self._max_state_age, ages)
        if self.lateness is not None:
            self.lateness.extend(cols["lateness"][m].tolist())

    @property
    def knows_fault(self) -> bool:
        """Whether the fault-error metrics mean anything here (no samples: NaN says so itself)."""
        return self.fault_samples > 0 or self.samples == 0

    @property
    def knows_estimate(self) -> bool:
        """Whether any sample has a fault estimate (a plant's run: whether the controller sent one)."""
        return self.estimate_samples > 0 or self.samples == 0

    def value(self, metric: str) -> float:
        """A metric of ``hil.scenario.config.METRICS`` over this window (the count metrics are the run's)."""
        if metric == "safe_cycles":
            return float(self.safe_cycles)
        if metric == "max_state_age":
            return self._max_state_age if self._ages else math.nan
        if metric == "wake_lateness_p99":
            if self.lateness is None:
                raise ValueError(f"window [{self.start}, {self.end}) keeps no lateness histogram")
            return self.lateness.percentile(99)
        n = self.samples
        if not n:
            return math.nan
        if metric == "max_abs_y":
            return self._max_abs_y
        if metric == "rms_y":
            return float(np.sqrt(self._sum_y2 / n))
        if metric == "max_abs_x2":
            return self._max_abs_x2
        if metric == "max_abs_fault_error":
            return self._max_abs_err
        if metric == "rms_fault_error":
            return float(np.sqrt(self._sum_err2 / n))
        if metric == "total_variation_u":
            return self._tv_u
        raise ValueError(f"unknown metric {metric!r}")


class WindowSource(Protocol):
    """Where ``phase_table`` and ``evaluate`` get a window's figures."""

    def window(self, start: float | None, end: float | None) -> WindowFigures: ...


class WholeRun:
    """Any window of a finished run, computed when asked from its trace (and cycle records)."""

    def __init__(self, trace: Trace, cycles: Sequence[Mapping[str, Any]] = ()):
        self.trace = trace
        self._cycles = _cycle_columns(cycles) if cycles else None

    @classmethod
    def of_records(cls, records: Sequence[Mapping[str, Any]], label: str = "") -> WholeRun:
        return cls(Trace.from_cycle_records(records, label), records)

    def window(self, start: float | None, end: float | None) -> WindowFigures:
        w = WindowFigures(start, end, lateness=self._cycles is not None)
        w.add_samples(self.trace.data)
        if self._cycles is not None:
            w.add_cycles(self._cycles)
        return w


class CycleWindows:
    """The windows a run is judged on, fed cycle records as the run goes: bounded memory.

    Records wait in a batch of at most ``batch`` (a second or so of cycles) and are then
    added to every window at once, with numpy; ``window()`` adds what is waiting first.
    Only windows named in ``lateness`` keep a lateness histogram (~300 kB each).
    """

    def __init__(self, windows: Iterable[Window], lateness: Iterable[Window] = (), batch: int = 128):
        wanted = set(lateness)
        self._windows = {
            w: WindowFigures(*w, lateness=w in wanted) for w in dict.fromkeys([*windows, *wanted])
        }
        self._pending: list[Mapping[str, Any]] = []
        self._batch = batch

    @property
    def retained(self) -> int:
        """Cycle records held right now (at most ``batch``)."""
        return len(self._pending)

    def add(self, record: Mapping[str, Any]) -> None:
        """One cycle record (the ``on_cycle`` hook); do not mutate it afterwards."""
        self._pending.append(record)
        if len(self._pending) >= self._batch:
            self.flush()

    def extend(self, records: Iterable[Mapping[str, Any]]) -> None:
        for r in records:
            self.add(r)

    def flush(self) -> None:
        batch, self._pending = self._pending, []
        if not batch:
            return
        samples = Trace.from_cycle_records(batch, "").data
        cycles = _cycle_columns(batch)
        for w in self._windows.values():
            w.add_samples(samples)
            w.add_cycles(cycles)

    def window(self, start: float | None, end: float | None) -> WindowFigures:
        self.flush()
        try:
            return self._windows[(start, end)]
        except KeyError:
            raise KeyError(f"window [{start}, {end}) was not tracked during the run") from None
