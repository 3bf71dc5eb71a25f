"""Figures in the layout of the paper's Fig. 3: fault, y, x2, u and s stacked over time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hil.trace import Trace

PANELS = (("f", "fault f(t)"), ("x1", "y = x1"), ("x2", "x2"), ("u", "u"), ("s", "s"))


def plot_fig3(traces: Sequence[Trace], path: str | Path, title: str = "") -> Path:
    """Write the stacked figure for one or more traces (overlaid with a legend)."""
    path = Path(path)
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(8, 10), constrained_layout=True)
    for i, tr in enumerate(traces):
        for ax, (col, _) in zip(axes, PANELS):
            if col == "f" and i > 0:
                continue  # the same fault for every trace: draw it once
            ax.plot(tr["t"], tr[col], lw=1.0, label=tr.label if col != "f" else "f(t)")
    for ax, (_, name) in zip(axes, PANELS):
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    if len(traces) > 1:
        axes[1].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
