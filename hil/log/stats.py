"""Streaming statistics of a run's timings: bounded memory however long the run.

``Distribution`` counts samples, keeps the exact min, max and mean, and an HDR histogram
(PyPI ``hdrhistogram``) of the values for percentiles. Values are seconds, recorded as
whole nanoseconds with 3 significant digits: a bucket is at most 1/1024 of its value wide
(exact below 2.048 us), so a percentile is within one bucket of numpy's exact one
(``np.percentile``, linear interpolation) and min/max are exact. The histogram has a
fixed size (~300 kB) whatever the number of samples, and is freed as soon as its
``Distribution`` is: ``hdrh``'s histogram and its encoder refer to each other, a reference
cycle that only the garbage collector would free, and the controller node runs with the
collector off (``hil.nodes.controller``), so the encoder's reference back is made weak.

This is the one place percentiles are computed: the run summary, ``hil report`` and the
``wake_lateness_p99`` criterion all go through it.
"""

from __future__ import annotations

import ctypes
import math
import sys
import weakref
from collections.abc import Iterable
from typing import Any

import numpy as np
from hdrh.histogram import HdrHistogram

NS = 1e9  # histogram units per second
HIGHEST_NS = 10**14  # ~28 h: larger values land in the top bucket (max stays exact)
DIGITS = 3  # significant digits of every bucket
SUMMARY_PERCENTILES = (50.0, 99.0)


def _histogram() -> HdrHistogram:
    """A new histogram that reference counting alone frees.

    ``HdrHistogram`` keeps an ``HdrHistogramEncoder`` (which owns the counts) that refers
    back to it: a cycle of ~300 kB. With the garbage collector disabled, as in the
    controller's real-time loop, every histogram dropped (one per timing per split log
    file) stayed in memory for good. The encoder only reads the histogram's sizes while the
    histogram is alive, so a weak reference serves it.
    """
    hist = HdrHistogram(1, HIGHEST_NS, DIGITS)
    hist.encoder.histogram = weakref.proxy(hist)
    return hist


class Distribution:
    """Count, min, max, mean and percentiles of a stream of values in seconds (>= 0).

    A negative value (which clocks should never give) is counted and kept in ``min``
    exactly but lands in the histogram's lowest bucket. NaN and None are not samples.
    """

    __slots__ = ("_hist", "count", "max", "min", "total")

    def __init__(self) -> None:
        self._hist = _histogram()
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    @classmethod
    def of(cls, values: Iterable[float | None]) -> Distribution:
        d = cls()
        d.extend(values)
        return d

    def add(self, value: float) -> None:
        """One sample; a few microseconds (pure Python), cheap enough for every cycle."""
        if value != value:  # NaN: not a measurement
            return
        self.count += 1
        self.total += value
        if value < self.min:
            self.min = value
        if value > self.max:
            self.max = value
        self._hist.record_value(min(max(int(value * NS + 0.5), 0), HIGHEST_NS))

    def reset(self) -> None:
        """Back to no samples, in place: the histogram's memory is reused, not allocated again
        (a split log's next file: no ~300 kB coming and going per timing and file, which
        the allocator would keep as a new high-water mark)."""
        h = self._hist
        ctypes.memset(h.counts, 0, ctypes.sizeof(h.counts))  # HdrHistogram.reset, without its Python loop
        h.total_count = 0
        h.min_value = sys.maxsize
        h.max_value = 0
        h.start_time_stamp_msec = sys.maxsize
        h.end_time_stamp_msec = 0
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def extend(self, values: Iterable[float | None]) -> None:
        for v in values:
            if v is not None:
                self.add(float(v))

    def merge(self, other: Distribution) -> None:
        """Add ``other``'s samples (e.g. the segments of a split log)."""
        self._hist.add(other._hist)
        self.count += other.count
        self.total += other.total
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    def __len__(self) -> int:
        return self.count

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def bucket_width(self, value: float) -> float:
        """Width in s of the histogram bucket ``value`` falls in: the resolution there."""
        ns = min(max(int(value * NS + 0.5), 0), HIGHEST_NS)
        h = self._hist
        return (h.get_highest_equivalent_value(ns) - h.get_lowest_equivalent_value(ns) + 1) / NS

    def count_over(self, threshold: float) -> int:
        """How many samples exceed ``threshold`` s, to within one bucket (1/1024 of it).

        The real-time runs count their pauses with it: wake-ups over half a period late.
        """
        if not self.count or threshold >= self.max:
            return 0
        if threshold < self.min:
            return self.count
        h = self._hist
        counts = np.ctypeslib.as_array(h.counts)[: h.counts_len]
        ns = min(max(int(threshold * NS + 0.5), 0), HIGHEST_NS)
        return int(counts[h.get_counts_array_index(ns) + 1 :].sum())

    def _at_ranks(self, ranks: np.ndarray) -> np.ndarray:
        """The values of the samples of these 0-based ranks: their bucket's middle, within [min, max].

        The smallest and the largest sample are known exactly: ranks 0 and count - 1 are.
        """
        h = self._hist
        counts = np.ctypeslib.as_array(h.counts)[: h.counts_len]
        index = np.searchsorted(np.cumsum(counts), ranks + 1)  # first bucket holding that many
        values = [h.get_value_from_index(int(i)) for i in index]
        mids = np.array(
            [(h.get_lowest_equivalent_value(v) + h.get_highest_equivalent_value(v)) / 2 for v in values]
        )
        mids /= NS
        out = np.clip(mids, self.min, self.max)
        out[ranks == 0] = self.min
        out[ranks == self.count - 1] = self.max
        return out

    def percentile(self, p: float) -> float:
        """As ``np.percentile(values, p)`` (linear), within one bucket; NaN without samples."""
        if not self.count:
            return math.nan
        if not 0.0 <= p <= 100.0:
            raise ValueError(f"percentile must be in [0, 100], got {p}")
        if p == 100.0:
            return self.max
        if p == 0.0:
            return self.min
        pos = (self.count - 1) * p / 100.0  # numpy's virtual index
        lo = math.floor(pos)
        v_lo, v_hi = self._at_ranks(np.array([lo, min(lo + 1, self.count - 1)]))
        return float(v_lo + (pos - lo) * (v_hi - v_lo))

    def summary(self) -> dict[str, Any] | None:
        """``{p50, p99, max, min, mean, count}`` (s), None without samples: the summaries' layout."""
        if not self.count:
            return None
        out: dict[str, Any] = {f"p{p:g}": self.percentile(p) for p in SUMMARY_PERCENTILES}
        out.update(max=self.max, min=self.min, mean=self.mean, count=self.count)
        return out

    def describe_ms(self) -> str:
        """``p50 0.012  p99 0.030  max 0.101 ms``, or ``n/a``: the printed summary's line."""
        s = self.summary()
        if s is None:
            return "n/a"
        return f"p50 {s['p50'] * 1e3:.3f}  p99 {s['p99'] * 1e3:.3f}  max {s['max'] * 1e3:.3f} ms"

    def describe_wakes(self, period: float) -> str:
        """``describe_ms`` of wake lateness and how many wake-ups were over half a period late.

        Those are the pauses of a real-time run: a plant step that late lands its state in
        the controller's next period beside the following one (a state skipped), a
        controller cycle that late finds both there. Runs report them so that what a pause
        of the machine cost can be told from what the code did.
        """
        return f"{self.describe_ms()}; {self.count_over(period / 2)} over Ts/2"


class CycleTimings:
    """Counts and timing distributions of cycle records (``hil.trace.cycle_record``), as they come.

    The layout of ``summary()`` is that of ``hil report``'s timing statistics and of a split
    log's per-file summary (``hil.log.recorder``).
    """

    def __init__(self) -> None:
        self.cycles = self.stepped = self.safe_cycles = 0
        self.lateness, self.compute, self.state_age = Distribution(), Distribution(), Distribution()

    @classmethod
    def of(cls, records: Iterable[Any]) -> CycleTimings:
        t = cls()
        for r in records:
            t.add(r)
        return t

    def reset(self) -> None:
        """Back to no cycles, reusing the distributions' memory."""
        self.cycles = self.stepped = self.safe_cycles = 0
        for d in (self.lateness, self.compute, self.state_age):
            d.reset()

    def add(self, rec: Any) -> None:
        self.cycles += 1
        self.stepped += bool(rec.get("stepped"))
        self.safe_cycles += rec.get("mode") == "SAFE"
        for name in ("lateness", "compute", "state_age"):
            v = rec.get(name)
            if isinstance(v, int | float):
                getattr(self, name).add(float(v))

    def summary(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "stepped": self.stepped,
            "safe_cycles": self.safe_cycles,
            "lateness_s": self.lateness.summary(),
            "compute_s": self.compute.summary(),
            "state_age_s": self.state_age.summary(),
        }
