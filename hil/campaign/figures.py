"""Figures of a study: one metric against the swept parameters (house style of hil.diagnose.plots).

A grid gives a line plot of the metric against the first key, one line per value of the
second (further keys averaged), and with two keys or more a heat map of the first two.
A Monte Carlo gives the metric against each sampled key (scatter) and its histogram.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _label(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _axis(values: Sequence[Any]) -> list[Any]:
    """The distinct values in order (numbers sorted; other values as first seen)."""
    distinct = list(dict.fromkeys(_hashable(v) for v in values))
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in distinct):
        return sorted(distinct)
    return distinct


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _numeric(axis: Sequence[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in axis)


def _mean(rows: Sequence[Mapping[str, Any]], metric: str) -> float:
    vals = [r.get(metric) for r in rows]
    vals = [v for v in vals if isinstance(v, int | float) and v is not None]
    return float(np.mean(vals)) if vals else float("nan")


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_study(
    rows: Sequence[Mapping[str, Any]],
    grid_keys: Sequence[str],
    sampled_keys: Sequence[str],
    metric: str,
    out: Path,
    title: str = "",
) -> list[Path]:
    """Write the study's figures into ``out``; returns their paths."""
    written = []
    ok = [r for r in rows if not r.get("error")]
    if sampled_keys:
        written.append(_monte_carlo(ok, sampled_keys, metric, out / f"sweep_{_file(metric)}_mc.png", title))
    elif grid_keys:
        written.append(_lines(ok, grid_keys, metric, out / f"sweep_{_file(metric)}_lines.png", title))
        if len(grid_keys) >= 2:
            written.append(_heatmap(ok, grid_keys, metric, out / f"sweep_{_file(metric)}_heatmap.png", title))
    return written


def _file(metric: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in metric)


def _lines(rows, keys, metric, path: Path, title: str) -> Path:
    x_key = keys[0]
    xs = _axis([r[x_key] for r in rows])
    series = _axis([r[keys[1]] for r in rows]) if len(keys) > 1 else [None]
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    pos = xs if _numeric(xs) else list(range(len(xs)))
    for s in series:
        sel = [r for r in rows if s is None or _hashable(r[keys[1]]) == s]
        ys = [_mean([r for r in sel if _hashable(r[x_key]) == x], metric) for x in xs]
        ax.plot(pos, ys, marker="o", lw=1.0, label=f"{keys[1]} = {_label(s)}" if s is not None else metric)
    if not _numeric(xs):
        ax.set_xticks(pos, [_label(x) for x in xs])
    ax.set_xlabel(x_key)
    ax.set_ylabel(metric + (" (mean over the other keys)" if len(keys) > 2 else ""))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _heatmap(rows, keys, metric, path: Path, title: str) -> Path:
    xk, yk = keys[0], keys[1]
    xs, ys = _axis([r[xk] for r in rows]), _axis([r[yk] for r in rows])
    grid = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            sel = [r for r in rows if _hashable(r[xk]) == x and _hashable(r[yk]) == y]
            grid[i, j] = _mean(sel, metric)
    fig, ax = plt.subplots(figsize=(1.2 * len(xs) + 3, 0.8 * len(ys) + 2.5), constrained_layout=True)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(xs)), [_label(x) for x in xs])
    ax.set_yticks(range(len(ys)), [_label(y) for y in ys])
    if grid.size <= 400:
        finite = grid[np.isfinite(grid)]
        mid = (finite.min() + finite.max()) / 2 if finite.size else 0.0
        for i in range(len(ys)):
            for j in range(len(xs)):
                v = grid[i, j]
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=8,
                        color="black" if np.isfinite(v) and v > mid else "white")  # fmt: skip
    ax.set_xlabel(xk)
    ax.set_ylabel(yk)
    fig.colorbar(im, ax=ax, label=metric + (" (mean over the other keys)" if len(keys) > 2 else ""))
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _monte_carlo(rows, keys, metric, path: Path, title: str) -> Path:
    fig, axes = plt.subplots(1, len(keys) + 1, figsize=(4 * (len(keys) + 1), 4), constrained_layout=True)
    values = np.array([r.get(metric, np.nan) for r in rows], dtype=float)
    for ax, key in zip(axes, keys):
        xs = [r[key] for r in rows]
        if _numeric(xs):
            ax.scatter(xs, values, s=10, alpha=0.7)
        else:
            cats = _axis(xs)
            ax.scatter([cats.index(_hashable(x)) for x in xs], values, s=10, alpha=0.7)
            ax.set_xticks(range(len(cats)), [_label(c) for c in cats])
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    finite = values[np.isfinite(values)]
    axes[-1].hist(finite, bins=max(5, min(50, finite.size // 5 or 5)))
    axes[-1].set_xlabel(metric)
    axes[-1].set_ylabel("runs")
    axes[-1].grid(True, alpha=0.3)
    fig.suptitle(f"{title}{': ' if title else ''}{len(rows)} runs")
    return _save(fig, path)
