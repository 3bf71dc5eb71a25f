"""Ablation of ANNEFTCS: what each part of the controller contributes (issue 11, item 2).

    PYTHONPATH=. python3 benchmarks/ablation.py [--workers 2] [--docs docs] [--no-plot]

Every variant below is the paper's design with one thing changed, run offline (``hil sim``:
``hil.sim.simulate.simulate``) on four fault shapes: the paper's Sec. 5.1 (system (17), fault (18),
the ANNEFTCS design ``hil sim --compare`` uses there), Sec. 5.2 (system (21), fault (22)), and
on the Sec. 5.2 plant a ramp and a chirp fault (``benchmarks/ablation/ablation_*.toml``). Each
variant is a set of scenario overrides applied and validated exactly as ``hil sweep --set``
does (``hil.campaign.runs.build_scenario``), so a row here is one ``hil sweep`` run and can be
reproduced with one ``hil sim`` of an edited file.

Writes ``docs/ablation.md`` (the tables, also printed) and ``docs/ablation_y.png`` (y(t) per
variant group and fault shape), ``docs/ablation_bars.png`` (max |y| and RMS y over the fault
phases per variant). The figures are per fault phase; the first phase (before any fault) is
left out: it is the same recovery from x(0) = (1, -1) for every variant (max |y| = 1 = x1(0)).

About 60 runs of 20-30 s each; under a minute on two cores.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hil.campaign.runs import build_scenario  # noqa: E402
from hil.scenario.criteria import PhaseRow, metric, phase_table  # noqa: E402

ABLATION_DIR = ROOT / "benchmarks" / "ablation"
CTRL = "controller.anneftcs."

#: The "off" learning rate. ``learning_rate`` must be > 0 (the firmware refuses 0, and a
#: firmware option only for this would widen the merge), so the estimator is switched off by
#: a rate so small that W moves by ~1e-9 over a run, together with zero initial weights: then
#: fhat = W^T phi stays at ~1e-9, i.e. the network term vanishes from u1 *and* from u2'. The
#: tiny rate alone would leave the seeded initial weights (uniform in [0, 0.001)) in place: a
#: frozen bias of up to 0.01, not "no estimator". The table's max |fhat| column shows the size.
LEARNING_OFF = 1e-7


@dataclass(frozen=True)
class Shape:
    """A fault shape: the scenario file it runs and the overrides that select ANNEFTCS."""

    name: str
    short: str  # column head of the summary
    title: str
    config: Path
    overrides: Mapping[str, Any] = field(default_factory=dict)


SHAPES: tuple[Shape, ...] = (
    Shape(
        "sec5_1",
        "Sec. 5.1",
        "Sec. 5.1: system (17), fault (18) 0.5 | sin(2 pi t / 8)",
        ROOT / "configs" / "paper_sec5_1_ismc.toml",
        {"run.controller": "anneftcs"},  # the file's own controller is the ISMC baseline
    ),
    Shape(
        "sec5_2",
        "Sec. 5.2",
        "Sec. 5.2: system (21), fault (22) 2 | sin(2 pi t / 10)",
        ROOT / "configs" / "paper_sec5_2.toml",
    ),
    Shape(
        "ramp",
        "ramp",
        "Ramp on system (21): 0 -> 2 (10-20 s), 2 -> -2 (20-30 s)",
        ABLATION_DIR / "ablation_ramp.toml",
    ),
    Shape(
        "chirp",
        "chirp",
        "Chirp on system (21): 0.1 -> 0.5 Hz (10-20 s), 0.5 -> 1 Hz (20-30 s)",
        ABLATION_DIR / "ablation_chirp.toml",
    ),
)


@dataclass(frozen=True)
class Variant:
    """One row: a name, the group it is plotted in, and how it changes the paper's design.

    ``scale`` multiplies the scenario's own value of a key (so the study follows the
    scenario files), ``set`` replaces a value outright.
    """

    name: str
    group: str
    scale: Mapping[str, float] = field(default_factory=dict)
    set: Mapping[str, Any] = field(default_factory=dict)

    def overrides(self, design: Mapping[str, Any]) -> dict[str, Any]:
        """The ``--set`` overrides of this variant for a scenario whose design is ``design``."""
        out: dict[str, Any] = {CTRL + k: design[k] * f for k, f in self.scale.items()}
        out.update({CTRL + k: v for k, v in self.set.items()})
        return out


ESTIMATOR_OFF = {"learning_rate": LEARNING_OFF, "weight_init_max": 0.0}

VARIANTS: tuple[Variant, ...] = (
    Variant("paper design", "structure"),
    Variant("estimator off", "structure", set=ESTIMATOR_OFF),
    Variant("integrator off", "structure", set={"integrator": False}),
    Variant("k x0.5", "gain k", scale={"k": 0.5}),
    Variant("k x2", "gain k", scale={"k": 2.0}),
    Variant("learning rate x0.1", "learning rate", scale={"learning_rate": 0.1}),
    Variant("learning rate x10", "learning rate", scale={"learning_rate": 10.0}),
    Variant("learning rate x100", "learning rate", scale={"learning_rate": 100.0}),
    Variant("sigma x0.5", "RBF layer", scale={"sigma": 0.5}),
    Variant("sigma x2", "RBF layer", scale={"sigma": 2.0}),
    Variant("centres 3 (~1/4)", "RBF layer", set={"centres": 3}),
    Variant("centres 40 (4x)", "RBF layer", set={"centres": 40}),
    # Issue 11: a faster estimator with a smaller switching gain, and the same without it.
    Variant("k 5, learning rate 5", "retuned", set={"k": 5.0, "learning_rate": 5.0}),
    Variant("k 5, estimator off", "retuned", set={"k": 5.0, **ESTIMATOR_OFF}),
)

GROUPS = ("structure", "gain k", "learning rate", "RBF layer", "retuned")
LOST = 1.5  # max |y| before the fault above this (x1(0) = 1): the variant lost the loop in the transient
OFF_SCALE = 4.0  # y(t) panels: lines whose max |y| exceeds this times the paper design's are clipped


@dataclass
class Result:
    """One run's figures (and y(t) for the figures); ``error`` when the run raised."""

    shape: str
    variant: str
    phases: list[PhaseRow]
    max_y: float  # over all fault phases
    rms_y: float  # over all fault phases
    max_fhat: float  # max |fhat| over the fault phases: the network's share of u
    pre_max_y: float = math.nan  # max |y| before the first fault: > x1(0) = 1 means the loop was lost
    t: Any = None
    y: Any = None
    error: str = ""
    elapsed: float = 0.0


def design_of(shape: Shape) -> dict[str, Any]:
    """The scenario's ``[controller.anneftcs]`` table: the paper's design the variants change."""
    return dict(tomllib.loads(shape.config.read_text())["controller"]["anneftcs"])


def fault_phases(scenario: Any) -> list[tuple[float, float]]:
    """The scenario's fault phases from the first fault piece on (the fault-free start is left out)."""
    first = min(p.start for p in scenario.fault.pieces)
    return [(a, b) for a, b in scenario.fault.phases(scenario.duration) if a >= first]


def overrides_for(shape: Shape, variant: Variant) -> dict[str, Any]:
    return {**shape.overrides, **variant.overrides(design_of(shape))}


def run_variant(shape: Shape, variant: Variant) -> Result:
    """Simulate one variant on one fault shape; a run that raises is a result (``error``)."""
    from hil.sim.simulate import simulate

    t0 = time.perf_counter()
    scenario = build_scenario(shape.config.read_text(), str(shape.config), overrides_for(shape, variant))
    phases = fault_phases(scenario)
    try:
        trace = simulate(scenario)
    except Exception as exc:  # a diverging variant is a finding, not a crash of the study
        nan = math.nan
        return Result(shape.name, variant.name, [], nan, nan, nan, error=str(exc).splitlines()[0])
    start, end = phases[0][0], phases[-1][1]
    mask = (trace["t"] >= start) & (trace["t"] < end)
    return Result(
        shape.name,
        variant.name,
        phase_table(trace, phases),
        metric(trace, "max_abs_y", start, end),
        metric(trace, "rms_y", start, end),
        float(abs(trace["fhat"][mask]).max()),
        metric(trace, "max_abs_y", 0.0, start),
        t=trace["t"].copy(),
        y=trace["x1"].copy(),
        elapsed=time.perf_counter() - t0,
    )


def _task(args: tuple[int, int]) -> Result:
    i, j = args
    return run_variant(SHAPES[i], VARIANTS[j])


def run_all(workers: int = 2) -> dict[tuple[str, str], Result]:
    """Every variant on every shape, on ``workers`` processes (1: in this process)."""
    tasks = [(i, j) for i in range(len(SHAPES)) for j in range(len(VARIANTS))]
    # The slow runs (40 centres) first, so that the pool does not end on one long straggler.
    tasks.sort(key=lambda ij: -VARIANTS[ij[1]].set.get("centres", 10))
    if workers <= 1:
        results = [_task(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_task, tasks))
    return {(r.shape, r.variant): r for r in results}


# --- tables -----------------------------------------------------------------------------


def _span(a: float, b: float) -> str:
    return f"{a:g}-{b:g}"


def row_cells(r: Result) -> list[str]:
    """A table row's cells: max |y|, RMS y, TV(u) per fault phase (as ``hil sim`` prints them), max |fhat|."""
    cells = [f"{p.max_abs_y:.5f}" for p in r.phases] + [f"{p.rms_y:.5f}" for p in r.phases]
    return [*cells, *(f"{p.total_variation_u:.2f}" for p in r.phases), f"{r.max_fhat:.2g}"]


def shape_table(shape: Shape, results: Mapping[tuple[str, str], Result]) -> str:
    """One Markdown table: a row per variant, max |y|, RMS y and TV(u) per fault phase.

    Numbers are printed as ``hil sim`` prints its phase table (5 decimals, TV 2), so that a
    row can be checked against ``hil sim`` output character for character.
    """
    phases = next(r.phases for v in VARIANTS if (r := results[(shape.name, v.name)]).phases)
    spans = [_span(p.start, p.end) for p in phases]
    head = ["variant"]
    head += [f"max\\|y\\| {s}" for s in spans] + [f"RMS y {s}" for s in spans]
    head += [f"TV(u) {s}" for s in spans] + ["max\\|fhat\\|"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for v in VARIANTS:
        r = results[(shape.name, v.name)]
        if r.error:
            lines.append(f"| {v.name} | " + " | ".join(["diverged"] * (len(head) - 1)) + " |")
            continue
        lines.append(f"| {v.name} | " + " | ".join(row_cells(r)) + " |")
    return "\n".join(lines)


def summary_table(results: Mapping[tuple[str, str], Result]) -> str:
    """max |y| / RMS y over all fault phases of each shape: the key figures on one line per variant."""
    head = ["variant"] + [s.short for s in SHAPES]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for v in VARIANTS:
        cells = []
        for s in SHAPES:
            r = results[(s.name, v.name)]
            lost = " (lost)" if r.pre_max_y > LOST else ""
            cells.append("diverged" if r.error else f"{r.max_y:.3f} / {r.rms_y:.4f}{lost}")
        lines.append(f"| {v.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _toml(v: Any) -> str:
    """A value as it would be written in the scenario file (``false``, ``0.02``)."""
    if isinstance(v, bool):
        return str(v).lower()
    return f"{v:.6g}" if isinstance(v, float) else repr(v)


def variants_legend() -> str:
    """What each row changes, in the scenario's own keys (all of ``[controller.anneftcs]``)."""
    design = design_of(SHAPES[1])
    out = []
    for v in VARIANTS[1:]:
        ov = v.overrides(design)
        out.append(f"- **{v.name}**: " + ", ".join(f"`{k.removeprefix(CTRL)} = {_toml(ov[k])}`" for k in ov))
    return "\n".join(out)


def markdown(results: Mapping[tuple[str, str], Result]) -> str:
    """The whole of ``docs/ablation.md``."""
    design = design_of(SHAPES[1])
    parts = [
        "# Ablation of ANNEFTCS",
        "",
        "Generated by `PYTHONPATH=. python3 benchmarks/ablation.py` (do not edit by hand).",
        "Each row is the paper's design (Sec. 5.2: "
        + ", ".join(
            f"{k} = {_toml(design[k])}" for k in ("c1", "c2", "k", "learning_rate", "sigma", "centres")
        )
        + ")",
        "with one thing changed. The first, fault-free phase is left out: it is the same recovery",
        "from x(0) = (1, -1) for every variant. max\\|fhat\\|: the largest \\|W^T phi\\| over the",
        f"fault phases. *(lost)*: max \\|y\\| exceeded {LOST:g} before the first fault.",
        "",
        variants_legend(),
        "",
        "## Summary: max \\|y\\| / RMS y over all fault phases",
        "",
        summary_table(results),
    ]
    for s in SHAPES:
        parts += ["", f"## {s.title}", "", f"`{s.config.relative_to(ROOT)}`", "", shape_table(s, results)]
    return "\n".join(parts) + "\n"


# --- figures ----------------------------------------------------------------------------


def plot_y(results: Mapping[tuple[str, str], Result], path: Path) -> Path:
    """y(t) over the fault phases: a row per fault shape, a column per group of variants."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(SHAPES), len(GROUPS), figsize=(4.2 * len(GROUPS), 2.6 * len(SHAPES)), sharex="row",
        constrained_layout=True,
    )  # fmt: skip
    for i, s in enumerate(SHAPES):
        for j, g in enumerate(GROUPS):
            ax = axes[i][j]
            names = ["paper design", *(v.name for v in VARIANTS if v.group == g and v.name != "paper design")]
            # The scale follows the paper design: a variant that loses the loop (y of 2..50)
            # would flatten every other line, so it is clipped and its max |y| put in the legend.
            ref = results[(s.name, "paper design")].max_y
            shown = [results[(s.name, n)].max_y for n in names if not results[(s.name, n)].error]
            top = max(m for m in shown if m <= OFF_SCALE * ref)
            for n in names:
                r = results[(s.name, n)]
                if r.error:
                    ax.plot([], [], label=f"{n} (diverged)")
                    continue
                keep = r.t >= r.phases[0].start - 1.0
                label = n if r.max_y <= 1.1 * top else f"{n} (off scale: max|y| {r.max_y:.2g})"
                ax.plot(r.t[keep], r.y[keep], lw=0.9, label=label, color="k" if n == "paper design" else None)
            ax.set_ylim(-1.1 * top, 1.1 * top)
            ax.legend(fontsize=6, loc="upper right")
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.set_title(g)
            if j == 0:
                ax.set_ylabel(f"y, {s.name}")
            if i == len(SHAPES) - 1:
                ax.set_xlabel("t [s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_bars(results: Mapping[tuple[str, str], Result], path: Path) -> Path:
    """max |y| and RMS y over the fault phases, a bar per shape for each variant (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, 1, figsize=(13, 7.5), sharex=True, constrained_layout=True)
    x = np.arange(len(VARIANTS))
    width = 0.8 / len(SHAPES)
    for ax, attr, label in ((axes[0], "max_y", "max |y|"), (axes[1], "rms_y", "RMS y")):
        for i, s in enumerate(SHAPES):
            vals = [getattr(results[(s.name, v.name)], attr) for v in VARIANTS]
            bars = ax.bar(x + (i - (len(SHAPES) - 1) / 2) * width, vals, width, label=s.name)
            # the paper design's level per shape, to read each bar against
            ax.axhline(vals[0], color=bars.patches[0].get_facecolor(), ls=":", lw=0.9)
        ax.set_yscale("log")
        ax.set_ylabel(f"{label} over the fault phases")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(SHAPES))
    axes[1].set_xticks(x, [v.name for v in VARIANTS], rotation=30, ha="right", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2; 1: no pool)")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs", help="where ablation.md and the PNGs go")
    ap.add_argument("--no-plot", action="store_true", help="tables only")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    results = run_all(args.workers)
    text = markdown(results)
    print(text)
    args.docs.mkdir(parents=True, exist_ok=True)
    (args.docs / "ablation.md").write_text(text)
    written = [args.docs / "ablation.md"]
    if not args.no_plot:
        written += [
            plot_y(results, args.docs / "ablation_y.png"),
            plot_bars(results, args.docs / "ablation_bars.png"),
        ]
    runs = len(results)
    cpu = sum(r.elapsed for r in results.values())
    print(
        f"{runs} runs, {cpu:.1f} s of simulation, {time.perf_counter() - t0:.1f} s wall on {args.workers} worker(s)"
    )
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
