"""Tune ANNEFTCS on the paper's Sec. 5.2 scenario: a study, its Pareto front, the design.

    python3 benchmarks/tune_sec5_2.py [--workers 2] [--fresh]

Issue 11, item 4. The paper's design (``configs/paper_sec5_2.toml``) leaves room on three
figures that pull against each other, all measured on the true output y = x1 and the
controller's command u of a 30 s ``hil sim`` run:

* ``peak``: max |y| over [10, 12) s, the fault onset (paper 0.412; goal <= 0.2);
* ``rms``: RMS y over [22, 30) s, the sinusoidal fault (paper 0.0186; goal <= 0.015);
* ``tv``: total variation of u over the *whole* run [0, 30) s, sum of |u(k+1) - u(k)|
  (paper 268.1; goal <= 2x the paper design's in the same case, see ``CASES``).

Why a study and not a formula: fast rejection of the step (large k, large 1/gamma) is
paid for in chattering and in how much sensor noise reaches u (s contains differences of
the measurement divided by Ts, so it carries ~ (c1 + 1) 0.14 of noise per 1e-3 of sensor
noise, and every gain that acts on s passes it on to u). The trade-off is drawn, not
guessed.

Stages (every run is ``hil.sim.simulate.simulate`` of the paper's file with dotted-key
overrides applied by ``hil.campaign.runs.build_scenario``, the function ``hil sweep`` uses):

1. a coarse grid over k, 1/gamma, delta, (c1, c2) and the RBF width sigma, each design run
   in ``SCREEN_CASES``: nominal and the two combined robustness cases (they bind);
2. refinement: around the three best designs, each parameter one step up and down
   (x and / 1.5, 1.5, 1.2, 1.2: four rounds), sigma leakage on/off, other RBF centres;
3. the robustness check of the best candidates in every case of ``CASES``; the chosen
   design is the one whose worst ratio (figure / goal) over all cases is lowest.

Outputs: ``docs/tuned_study.csv`` (every design and case run: parameters, the three
figures, stage, on the nominal Pareto front or not), ``docs/tuned_pareto.png`` (the three
2-D projections of the nominal figures, front highlighted, paper and tuned marked) and a
Markdown table on stdout (as in README "A tuned design"). Runs are journalled in
``/tmp/tune_sec5_2-<code>.jsonl``, a cache: an interrupted study resumes, and only the designs
this study plans count, so the result is a fresh run's; ``--fresh`` empties the cache.
``<code>`` is a hash of everything a row depends on (the firmware, hil's sources, the
scenario files and this script), so a row measured by other code is never reused.
The study is deterministic (no random draws), so a fresh run gives the same table.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PAPER_FILE = ROOT / "configs" / "paper_sec5_2.toml"


def code_version() -> str:
    """A hash of the code and data a study row depends on: the journal's key."""
    h = hashlib.sha256()
    files = [Path(__file__).resolve(), *sorted((ROOT / "configs").glob("*.toml"))]
    for pkg in ("firmware_model", "hil"):
        files += sorted((ROOT / pkg).rglob("*.py"))
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


JOURNAL = Path(f"/tmp/tune_sec5_2-{code_version()}.jsonl")
A = "controller.anneftcs."

#: The goals of issue 11, item 4.
PEAK_MAX = 0.2
RMS_MAX = 0.015
TV_FACTOR = 2.0

#: Robustness cases: ``[plant.realism]`` keys. Noise is seeded (7), as a test must be.
NOISE = {"plant.realism.noise_std": 1e-3, "plant.realism.seed": 7}
CASES: dict[str, dict[str, Any]] = {
    "nominal": {},
    "gain 0.8": {"plant.realism.input_gain": 0.8},
    "gain 1.2": {"plant.realism.input_gain": 1.2},
    "noise 1e-3": dict(NOISE),
    "delay 1": {"plant.realism.delay": 1},
    "gain 0.8 + noise + delay": {"plant.realism.input_gain": 0.8, **NOISE, "plant.realism.delay": 1},
    "gain 1.2 + noise + delay": {"plant.realism.input_gain": 1.2, **NOISE, "plant.realism.delay": 1},
}
#: Cases every design of the grid and the refinement is run in: the two combined cases bind
#: (noise sets the total variation, gain 0.8 the onset peak, gain 1.2 the smallest TV goal).
SCREEN_CASES = ("nominal", "gain 0.8 + noise + delay", "gain 1.2 + noise + delay")
ROUNDS = (1.5, 1.5, 1.2, 1.2)  # refinement steps: x and / this factor per parameter

#: The paper's values of the keys the study varies.
PAPER: dict[str, Any] = {
    "c1": 12.0, "c2": 36.0, "k": 15.0, "learning_rate": 0.2, "delta": 0.05,
    "sigma": 2.0, "centres": 10, "leakage": "none", "leakage_gain": 0.0,
}  # fmt: skip
KEYS = tuple(PAPER)

GRID: dict[str, Sequence[Any]] = {
    "poles": [(12.0, 36.0), (20.0, 100.0)],  # (c1, c2): double pole at -6 (paper) or -10
    "k": [5.0, 15.0, 40.0],
    "learning_rate": [1.0, 3.0],
    "delta": [0.05, 0.5, 2.0],
    "sigma": [0.5, 2.0],
}


def design(**changes: Any) -> dict[str, Any]:
    """A full design: the paper's values with ``changes``."""
    d = {**PAPER, **changes}
    if d["leakage"] == "none":
        d["leakage_gain"] = 0.0
    return d


def key(d: Mapping[str, Any]) -> str:
    """A design's identity in the journal (its values in ``KEYS`` order)."""
    return json.dumps([d[k] for k in KEYS])


def overrides(d: Mapping[str, Any], case: str) -> dict[str, Any]:
    """The dotted scenario keys of design ``d`` in robustness case ``case``."""
    ov = {A + k: v for k, v in d.items()}  # leakage_gain 0 with leakage "none" is the default
    return {**ov, **CASES[case]}


def figures(trace: Any) -> dict[str, float]:
    """The three figures of a run (``hil.scenario.criteria.metric``: true state, commanded u)."""
    from hil.scenario.criteria import metric

    return {
        "peak": metric(trace, "max_abs_y", 10.0, 12.0),
        "rms": metric(trace, "rms_y", 22.0, 30.0),
        "tv": metric(trace, "total_variation_u", 0.0, 30.0),
    }


def run(task: tuple[str, dict[str, Any], str]) -> dict[str, Any]:
    """One simulation (in a worker): a diverged run is a result (inf figures), not a crash."""
    from hil.campaign.runs import build_scenario
    from hil.sim.simulate import simulate

    dkey, d, case = task
    row: dict[str, Any] = {"design": dkey, "case": case, **d, "error": ""}
    try:
        scenario = build_scenario(PAPER_FILE.read_text(), str(PAPER_FILE), overrides(d, case))
        row.update(figures(simulate(scenario)))
    except Exception as exc:  # the plant diverged: the design fails this case
        row.update({"peak": math.inf, "rms": math.inf, "tv": math.inf, "error": type(exc).__name__})
    return row


class Study:
    """The journal of runs, keyed by (design, case); runs only what it does not hold."""

    def __init__(self, workers: int, fresh: bool):
        self.workers = workers
        self.rows: dict[tuple[str, str], dict[str, Any]] = {}
        self.stage: dict[str, str] = {}
        if fresh:
            JOURNAL.unlink(missing_ok=True)
        if JOURNAL.exists():
            for line in JOURNAL.read_text().splitlines():
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:  # a torn last line: run again
                    continue
                self.rows[(r["design"], r["case"])] = r

    def evaluate(self, designs: Iterable[Mapping[str, Any]], cases: Sequence[str], stage: str) -> None:
        """Run every (design, case) not yet journalled, two workers by default."""
        todo = []
        for d in designs:
            k = key(d)
            self.stage.setdefault(k, stage)
            todo += [(k, dict(d), c) for c in cases if (k, c) not in self.rows]
        if not todo:
            return
        print(f"{stage}: {len(todo)} runs", file=sys.stderr, flush=True)
        with ProcessPoolExecutor(self.workers) as pool, JOURNAL.open("a") as journal:
            for i, row in enumerate(pool.map(run, todo, chunksize=2), 1):
                self.rows[(row["design"], row["case"])] = row
                journal.write(json.dumps(row) + "\n")
                journal.flush()
                if i % 20 == 0:
                    print(f"  {i}/{len(todo)}", file=sys.stderr, flush=True)

    def get(self, d: Mapping[str, Any] | str, case: str) -> dict[str, Any] | None:
        return self.rows.get((d if isinstance(d, str) else key(d), case))

    def designs(self) -> dict[str, dict[str, Any]]:
        """Every design this study evaluated, by key. The journal is only a cache: rows of
        other (earlier) studies in it are not part of this one, so the result is what a
        fresh run gives."""
        return {dk: {k: self.rows[(dk, "nominal")][k] for k in KEYS} for dk in self.stage}


def limits(study: Study) -> dict[str, dict[str, float]]:
    """Per case the goals: peak and RMS fixed, TV(u) twice the paper design's in that case."""
    paper = design()
    out = {}
    for case in CASES:
        tv = study.get(paper, case)
        assert tv is not None
        out[case] = {"peak": PEAK_MAX, "rms": RMS_MAX, "tv": TV_FACTOR * tv["tv"]}
    return out


def ratio(row: Mapping[str, Any], lim: Mapping[str, float]) -> float:
    """The worst of figure / goal: <= 1 meets all three goals of that case."""
    return max(row[m] / lim[m] for m in ("peak", "rms", "tv"))


def worst(study: Study, dkey: str, cases: Iterable[str], lim: Mapping[str, Mapping[str, float]]) -> float:
    """The worst ratio over ``cases`` (inf if a case is missing or diverged)."""
    out = 0.0
    for c in cases:
        r = study.get(dkey, c)
        out = max(out, math.inf if r is None else ratio(r, lim[c]))
    return out


def pareto(points: Sequence[tuple[float, float, float]]) -> list[bool]:
    """Which points no other point dominates (<= in all three figures, < in one)."""
    out = []
    for p in points:
        dominated = any(
            all(q[i] <= p[i] for i in range(3)) and any(q[i] < p[i] for i in range(3)) for q in points
        )
        out.append(not dominated and all(math.isfinite(v) for v in p))
    return out


def neighbours(d: Mapping[str, Any], step: float) -> list[dict[str, Any]]:
    """One step (x and / ``step``) in each parameter, leakage on/off, other centres."""
    out = []
    for name in ("k", "learning_rate", "delta", "sigma", "c2"):
        for f in (1.0 / step, step):
            out.append(design(**{**d, name: round(d[name] * f, 4)}))
    for f in (1.0 / step, step):  # both poles moved together: c2 = (c1 / 2)^2 stays a double pole
        c1 = round(d["c1"] * f, 3)
        out.append(design(**{**d, "c1": c1, "c2": round(c1 * c1 / 4.0, 3)}))
    if d["leakage"] == "none":
        for g in (1.0, 3.0):
            if 0.01 * d["learning_rate"] * g < 1.0:
                out.append(design(**{**d, "leakage": "sigma", "leakage_gain": g}))
    else:
        out.append(design(**{**d, "leakage": "none"}))
        out.append(design(**{**d, "leakage_gain": round(d["leakage_gain"] * 2.0, 4)}))
    out.append(design(**{**d, "centres": 20 if d["centres"] == 10 else 10}))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fresh", action="store_true", help="forget the journal, run everything again")
    ap.add_argument("--top", type=int, default=6, help="candidates checked in every case")
    args = ap.parse_args(argv)
    study = Study(args.workers, args.fresh)

    paper = design()
    study.evaluate([paper], list(CASES), "paper")
    lim = limits(study)

    grid = [
        design(c1=c1, c2=c2, k=k, learning_rate=lr, delta=dl, sigma=sg)
        for (c1, c2) in GRID["poles"] for k in GRID["k"] for lr in GRID["learning_rate"]
        for dl in GRID["delta"] for sg in GRID["sigma"]
    ]  # fmt: skip
    study.evaluate(grid, SCREEN_CASES, "grid")

    def screened() -> list[str]:
        ds = [dk for dk in study.designs() if all(study.get(dk, c) is not None for c in SCREEN_CASES)]
        return sorted(ds, key=lambda dk: (worst(study, dk, SCREEN_CASES, lim), dk))

    for rnd, step in enumerate(ROUNDS, 1):
        best = screened()[:3]
        around = [n for dk in best for n in neighbours(study.designs()[dk], step)]
        study.evaluate(around, SCREEN_CASES, f"refine {rnd}")

    candidates = screened()[: args.top]
    study.evaluate([study.designs()[dk] for dk in candidates], list(CASES), "robustness")
    chosen = min(candidates, key=lambda dk: (worst(study, dk, CASES, lim), dk))

    write_outputs(study, lim, paper, chosen)
    return 0


def write_outputs(study: Study, lim: Mapping[str, Mapping[str, float]], paper: dict[str, Any], chosen: str) -> None:
    """The CSV of the study, the Pareto figure and the Markdown table of the two designs."""
    designs = study.designs()
    keys = list(designs)
    nominal = [study.get(dk, "nominal") for dk in keys]
    points = [(r["peak"], r["rms"], r["tv"]) for r in nominal if r is not None]
    front = dict(zip(keys, pareto(points)))

    docs = ROOT / "docs"
    with (docs / "tuned_study.csv").open("w", newline="") as fh:
        cols = ["stage", "case", *KEYS, "peak", "rms", "tv", "pareto", "meets", "error"]
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        mine = {dkc: r for dkc, r in study.rows.items() if dkc[0] in designs}
        for (dk, case), r in sorted(mine.items(), key=lambda kv: (list(CASES).index(kv[0][1]), kv[0][0])):
            w.writerow(
                {
                    **r, "stage": study.stage.get(dk, ""), "pareto": front.get(dk, False),
                    "meets": ratio(r, lim[case]) <= 1.0,
                    **{m: f"{r[m]:.6g}" for m in ("peak", "rms", "tv")},
                }
            )  # fmt: skip

    plot(study, keys, front, key(paper), chosen, docs / "tuned_pareto.png", lim["nominal"])
    report(study, lim, key(paper), chosen, front)


def plot(
    study: Study, keys: Sequence[str], front: Mapping[str, bool], paper: str, chosen: str,
    out: Path, lim: Mapping[str, float],
) -> None:  # fmt: skip
    """Three 2-D projections of the nominal (peak, RMS, TV) cloud; front, goals, the two designs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    names = {"peak": "max |y| over [10, 12) s", "rms": "RMS y over [22, 30) s", "tv": "TV(u) over [0, 30)"}
    pairs = [("peak", "rms"), ("peak", "tv"), ("rms", "tv")]
    rows = {dk: study.get(dk, "nominal") for dk in keys}
    ok = {dk: r for dk, r in rows.items() if r is not None and math.isfinite(r["tv"])}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (a, b) in zip(axes, pairs):
        xs = [r[a] for dk, r in ok.items() if not front[dk]]
        ys = [r[b] for dk, r in ok.items() if not front[dk]]
        ax.scatter(xs, ys, s=10, c="0.7", label="explored design")
        fx = [r[a] for dk, r in ok.items() if front[dk]]
        fy = [r[b] for dk, r in ok.items() if front[dk]]
        ax.scatter(fx, fy, s=22, c="tab:blue", label="Pareto front (3 figures)")
        for dk, style, label in ((paper, "s", "paper design"), (chosen, "*", "tuned design")):
            r = ok[dk]
            ax.scatter([r[a]], [r[b]], marker=style, s=160, c="tab:red" if dk == chosen else "k",
                       zorder=5, label=label)  # fmt: skip
        ax.axvline(lim[a], ls="--", c="tab:green", lw=1)
        ax.axhline(lim[b], ls="--", c="tab:green", lw=1, label="goal")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())  # log-axis minor labels overlap
        ax.set_xlabel(names[a])
        ax.set_ylabel(names[b])
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle("ANNEFTCS on Sec. 5.2: designs explored by benchmarks/tune_sec5_2.py (nominal plant)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def report(
    study: Study, lim: Mapping[str, Mapping[str, float]], paper: str, chosen: str, front: Mapping[str, bool]
) -> None:
    """The design and the figures of both designs in every case, as Markdown."""
    d = study.designs()[chosen]
    print("chosen design:", {k: d[k] for k in KEYS})
    n = len(study.designs())
    runs = sum(dk in study.stage for dk, _ in study.rows)
    print(f"{n} designs, {runs} runs, {sum(front.values())} on the nominal front")
    print("\n| case | paper: max\\|y\\| [10,12) | RMS y [22,30) | TV(u) | tuned: max\\|y\\| | RMS y | TV(u) "
          "| TV goal (2x paper) | tuned meets |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for case in CASES:
        p, t = study.get(paper, case), study.get(chosen, case)
        assert p is not None and t is not None
        meets = "yes" if ratio(t, lim[case]) <= 1.0 else "**no**"
        print(
            f"| {case} | {p['peak']:.4f} | {p['rms']:.5f} | {p['tv']:.1f} | {t['peak']:.4f} | "
            f"{t['rms']:.5f} | {t['tv']:.1f} | {lim[case]['tv']:.1f} | {meets} |"
        )
    print(f"\nworst ratio figure/goal of the tuned design over all cases: {worst(study, chosen, CASES, lim):.3f}")


if __name__ == "__main__":
    raise SystemExit(main())
