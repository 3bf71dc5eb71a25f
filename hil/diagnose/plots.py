"""Figures in the layout of the paper's Fig. 3 (fault, y, x2, u and s stacked over time), the
fault estimator's figure, and the marks every time plot of a report carries.

The marks (SAFE cycles shaded, overrun cycles drawn as red bands) are what a reader of a
report looks for first when a run misbehaved, so every time axis gets them, drawn by the one
function ``draw_marks``; the plotting functions return what they drew (``Drawn``) so that a
test can hold the figure to the log's records instead of trusting a picture.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from hil.trace import Trace

PANELS = (("f", "fault f(t)"), ("x1", "y = x1"), ("x2", "x2"), ("u", "u"), ("s", "s"))
OVERRUN_COLOR = "tab:red"
SAFE_ALPHA = 0.18


@dataclass(frozen=True)
class Span:
    """``[start, end)`` s of run time covering ``cycles`` cycles (SAFE ones, or skipped ones)."""

    start: float
    end: float
    cycles: int


@dataclass(frozen=True)
class RunMarks:
    """What to mark on a run's time plots: its SAFE stretches and its overrun (skipped) cycles."""

    safe: tuple[Span, ...] = ()
    overruns: tuple[Span, ...] = ()


@dataclass
class Drawn:
    """A written figure and what it shows: the legend texts and, per run label, the spans shaded.

    ``safe``/``overruns`` are the spans as drawn on each time axis (``time_axes`` of them).
    """

    path: Path
    legend: list[str] = field(default_factory=list)
    safe: dict[str, list[Span]] = field(default_factory=dict)
    overruns: dict[str, list[Span]] = field(default_factory=dict)
    time_axes: int = 0


@dataclass(frozen=True)
class FaultRate:
    """f'(t) to draw under fhat, and how it was obtained (``analytic`` or ``differences``)."""

    t: np.ndarray
    value: np.ndarray
    method: str


def draw_marks(ax: Axes, marks: RunMarks, color: Any) -> tuple[list[Span], list[Span]]:
    """Shade SAFE spans in the run's colour and band overrun spans in red; returns what it drew.

    A one-cycle overrun is too narrow to see at a 30 s scale, so each also gets a line.
    """
    for s in marks.safe:
        ax.axvspan(s.start, s.end, color=color, alpha=SAFE_ALPHA, lw=0)
    for s in marks.overruns:
        ax.axvspan(s.start, s.end, color=OVERRUN_COLOR, alpha=0.35, lw=0)
        ax.axvline(s.start, color=OVERRUN_COLOR, lw=0.6, ls=":")
    return list(marks.safe), list(marks.overruns)


def _mark_legend(ax: Axes, runs: Sequence[tuple[str, RunMarks]], colors: Sequence[Any]) -> None:
    """Add "SAFE" / "overrun" keys to ``ax``'s legend when there is anything of the kind."""
    handles, labels = ax.get_legend_handles_labels()
    for (label, m), c in zip(runs, colors):
        if m.safe:
            handles.append(Patch(color=c, alpha=SAFE_ALPHA * 2))
            labels.append(f"SAFE ({label})" if len(runs) > 1 else "SAFE")
    if any(m.overruns for _, m in runs):
        handles.append(Line2D([], [], color=OVERRUN_COLOR, lw=4, alpha=0.5))
        labels.append("overrun (skipped cycles)")
    if handles:
        ax.legend(handles, labels, loc="upper right", fontsize=7)


def _record(drawn: Drawn, label: str, spans: tuple[list[Span], list[Span]], first: bool) -> None:
    if first:
        drawn.safe[label], drawn.overruns[label] = spans


def _finish(fig: Any, drawn: Drawn, legend_ax: Axes) -> Drawn:
    leg = legend_ax.get_legend()
    drawn.legend = [t.get_text() for t in leg.get_texts()] if leg is not None else []
    drawn.path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(drawn.path, dpi=110)
    plt.close(fig)
    return drawn


def plot_panels(
    traces: Sequence[Trace],
    path: str | Path,
    title: str = "",
    marks: Sequence[RunMarks] | None = None,
) -> Drawn:
    """The stacked Fig. 3 layout for one or more traces, with each run's fault estimate over f.

    f is the same for every trace and drawn once; ``marks`` (one per trace) shade every panel.
    """
    drawn = Drawn(Path(path))
    marks = list(marks) if marks is not None else [RunMarks()] * len(traces)
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(8, 10), constrained_layout=True)
    colors = [f"C{i + 1}" for i in range(len(traces))]
    for i, (tr, m, c) in enumerate(zip(traces, marks, colors)):
        for j, (ax, (col, _)) in enumerate(zip(axes, PANELS)):
            _record(drawn, tr.label, draw_marks(ax, m, c), j == 0)
            if col == "f":
                if i == 0:
                    ax.plot(tr["t"], tr["f"], lw=1.4, color="k", label="f(t)")
                ax.plot(
                    tr["t"],
                    tr["fault_estimate"],
                    lw=0.9,
                    ls="--",
                    color=c,
                    label=f"fault estimate ({tr.label})",
                )
            else:
                ax.plot(tr["t"], tr[col], lw=1.0, color=c, label=tr.label)
    drawn.time_axes = len(PANELS)
    for ax, (_, name) in zip(axes, PANELS):
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    _mark_legend(axes[1], [(tr.label, m) for tr, m in zip(traces, marks)], colors)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return _finish(fig, drawn, axes[1])


def plot_fig3(
    traces: Sequence[Trace], path: str | Path, title: str = "", marks: Sequence[RunMarks] | None = None
) -> Path:
    """Write the stacked figure for one or more traces (overlaid with a legend)."""
    return plot_panels(traces, path, title, marks).path


def _robust_limits(values: Sequence[np.ndarray]) -> tuple[float, float] | None:
    """y limits that a difference spike at a fault step (0.5 / Ts = 50) does not flatten."""
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.array([])
    if finite.size == 0:
        return None
    lo, hi = np.percentile(finite, [0.5, 99.5])
    pad = 0.1 * (hi - lo) or 0.5
    return float(lo - pad), float(hi + pad)


def plot_fault_estimates(
    traces: Sequence[Trace],
    rates: Sequence[FaultRate | None],
    path: str | Path,
    marks: Sequence[RunMarks] | None = None,
) -> Drawn:
    """Two panels: the fault estimate over the true f, and fhat (the RBF network's estimate of
    the fault's change rate) over f'. f' is the first run's that has one (the same fault)."""
    drawn = Drawn(Path(path))
    marks = list(marks) if marks is not None else [RunMarks()] * len(traces)
    fig, (ax_f, ax_r) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), constrained_layout=True)
    colors = [f"C{i + 1}" for i in range(len(traces))]
    rate = next((r for r in rates if r is not None), None)
    for i, (tr, m, c) in enumerate(zip(traces, marks, colors)):
        for j, ax in enumerate((ax_f, ax_r)):
            _record(drawn, tr.label, draw_marks(ax, m, c), j == 0)
        if i == 0:
            ax_f.plot(tr["t"], tr["f"], color="k", lw=1.4, label="f (recorded)")
        ax_f.plot(tr["t"], tr["fault_estimate"], color=c, lw=0.9, ls="--", label=tr.label)
        ax_r.plot(tr["t"], tr["fhat"], color=c, lw=0.9, label=tr.label)
    drawn.time_axes = 2
    if rate is not None:
        how = "analytic, from the fault profile" if rate.method == "analytic" else "differences of recorded f"
        ax_r.plot(rate.t, rate.value, color="k", lw=1.4, label=f"f' ({how})", zorder=1)
        if rate.method == "differences":  # a step's spike would flatten everything else
            lim = _robust_limits([rate.value, *(tr["fhat"] for tr in traces)])
            if lim is not None:
                ax_r.set_ylim(*lim)
    ax_f.set_ylabel("f, fault estimate")
    ax_r.set_ylabel("f', fhat")
    ax_f.set_title("fault estimate over f;  fhat (estimated change rate) over f'")
    for ax in (ax_f, ax_r):
        ax.grid(True, alpha=0.3)
    ax_r.legend(loc="upper right", fontsize=7)
    _mark_legend(ax_f, [(tr.label, m) for tr, m in zip(traces, marks)], colors)
    ax_r.set_xlabel("t [s]")
    return _finish(fig, drawn, ax_f)


def plot_modes(
    runs: Sequence[tuple[str, Sequence[Mapping[str, Any]], RunMarks]],
    path: str | Path,
    levels: Mapping[str, int],
) -> Drawn:
    """The controller mode of each run over time, with its SAFE and overrun marks."""
    drawn = Drawn(Path(path))
    fig, ax = plt.subplots(figsize=(8, 3), constrained_layout=True)
    colors = [f"C{i + 1}" for i in range(len(runs))]
    for (label, cycles, m), c in zip(runs, colors):
        _record(drawn, label, draw_marks(ax, m, c), True)
        t = [r.get("t") for r in cycles]
        level = [levels.get(str(r.get("mode")), -1) for r in cycles]
        ax.step(t, level, where="post", label=label, color=c)
    drawn.time_axes = 1
    ax.set_yticks(list(levels.values()), list(levels))
    ax.set_xlabel("t [s]")
    ax.set_title("controller mode")
    ax.grid(True, alpha=0.3)
    _mark_legend(ax, [(label, m) for label, _, m in runs], colors)
    return _finish(fig, drawn, ax)


def plot_lateness(runs: Sequence[tuple[str, Sequence[Mapping[str, Any]]]], path: str | Path) -> Drawn:
    """Histogram of each run's wake lateness (no time axis: no marks)."""
    drawn = Drawn(Path(path))
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    for i, (label, cycles) in enumerate(runs):
        late = np.asarray([r.get("lateness") for r in cycles if r.get("lateness") is not None], dtype=float)
        if late.size:
            ax.hist(late * 1e3, bins=60, alpha=0.6, label=label, log=True, color=f"C{i + 1}")
    ax.set_xlabel("wake lateness [ms]")
    ax.set_title("wake lateness (lockstep and simulated runs wake on arrival: 0)")
    ax.set_ylabel("cycles")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _finish(fig, drawn, ax)
