"""Diagnosis report of one or more logs: figures, a per-phase metrics table, frame and timing statistics."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import UserError
from hil.metrics import phase_table
from hil.plotting import plot_fig3, plt
from hil.stats import CycleTimings
from hil.trace import Trace
from hil.windows import WholeRun

MODE_LEVELS = {"INIT": 0, "RUN": 1, "SAFE": 2, "STOPPED": 3}
#: Cycle-record fields the report reads from every cycle (the plotted ones may be missing).
NEEDS = ("t", "stepped", "mode", "lateness", "compute", "state_age")


def transport_of(frames: Sequence[Mapping[str, Any]]) -> str:
    """``can``, ``mavlink`` (or ``can+mavlink``) by the records' keys, ``none`` without any.

    A ``/can/frames`` record always has an ``id``, a ``/mavlink/frames`` one never (its
    ``msgid`` is absent for bytes that are no packet); the report takes whichever topic the
    run's log filled.
    """
    kinds = {"can" if "id" in f else "mavlink" for f in frames}  # a packet-less MAVLink record has no msgid
    return "+".join(sorted(kinds)) or "none"


def frame_stats(frames: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Frames (CAN) or packets (MAVLink) received, sent, accepted and rejected by reason.

    Counted from the log's own records, so a rejected one counts whatever refused it (the
    codec, or the port: ``stale``, ``repeated``). For MAVLink, ``accepted`` is every received
    packet not refused, heartbeats and other messages included (the run summary's
    ``accepted`` counts the values the node took), and ``messages`` counts packets per
    message name and direction.
    """
    rx = [f for f in frames if f["direction"] == "rx"]
    rejected = Counter(f["reject"] for f in rx if f.get("reject"))
    out: dict[str, Any] = {
        "transport": transport_of(frames),
        "received": len(rx),
        "sent": sum(1 for f in frames if f["direction"] == "tx"),
        "accepted": len(rx) - sum(rejected.values()),
        "rejected": dict(sorted(rejected.items())),
    }
    if "mavlink" in out["transport"]:
        names = Counter((f.get("name") or "(no packet)", f["direction"]) for f in frames if "id" not in f)
        out["messages"] = {
            name: {d: names[(name, d)] for d in ("rx", "tx") if names[(name, d)]}
            for name in sorted({n for n, _ in names})
        }
    return out


def timing_stats(cycles: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    return CycleTimings.of(cycles).summary()


def log_metrics(
    label: str,
    cycles: Sequence[Mapping[str, Any]],
    frames: Sequence[Mapping[str, Any]],
    phases: Sequence[tuple[float, float]],
) -> dict[str, Any]:
    return {
        "label": label,
        "phases": [row.__dict__ for row in phase_table(WholeRun.of_records(cycles, label), phases)],
        "frames": frame_stats(frames),
        "timing": timing_stats(cycles),
    }


def _fmt(v: float | None, spec: str = ".5f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, spec)


def markdown(metrics: Sequence[Mapping[str, Any]]) -> str:
    out = ["# Run report", ""]
    for m in metrics:
        out += [
            f"## {m['label']}",
            "",
            "| phase [s] | max abs y | RMS y | RMS fault-estimate error | TV(u) |",
            "|---|---|---|---|---|",
        ]
        for p in m["phases"]:
            out.append(
                f"| {p['start']:g}-{p['end']:g} | {_fmt(p['max_abs_y'])} | {_fmt(p['rms_y'])} | "
                f"{_fmt(p['rms_fault_error'])} | {_fmt(p['total_variation_u'], '.2f')} |"
            )
        f = m["frames"]
        rej = ", ".join(f"{k} {v}" for k, v in f["rejected"].items()) or "none"
        # CAN keeps the line it always had ("Frames: ..."); MAVLink counts packets.
        what = {"mavlink": "MAVLink packets", "can+mavlink": "Frames and MAVLink packets"}.get(
            f.get("transport", "can"), "Frames"
        )
        out += [
            "",
            f"{what}: received {f['received']}, sent {f['sent']}, accepted {f['accepted']}, rejected: {rej}.",
            "",
        ]
        if f.get("messages"):
            out += ["| MAVLink message | received | sent |", "|---|---|---|"]
            out += [f"| {n} | {c.get('rx', 0)} | {c.get('tx', 0)} |" for n, c in f["messages"].items()]
            out.append("")
        t = m["timing"]
        out += [
            f"Cycles: {t['cycles']} ({t['stepped']} with a fresh state, {t['safe_cycles']} in SAFE).",
            "",
            "| timing | p50 [ms] | p99 [ms] | max [ms] |",
            "|---|---|---|---|",
        ]
        for key, name in (
            ("lateness_s", "wake lateness"),
            ("compute_s", "compute"),
            ("state_age_s", "state age"),
        ):
            v = t[key]
            if v is None:
                out.append(f"| {name} | n/a | n/a | n/a |")
            else:
                out.append(f"| {name} | {v['p50'] * 1e3:.3f} | {v['p99'] * 1e3:.3f} | {v['max'] * 1e3:.3f} |")
        out.append("")
    return "\n".join(out)


def plot_lateness(logs: Sequence[tuple[str, Sequence[Mapping[str, Any]]]], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    for label, cycles in logs:
        late = np.asarray([c["lateness"] for c in cycles], dtype=float) * 1e3
        if late.size:
            ax.hist(late, bins=60, alpha=0.6, label=label, log=True)
    ax.set_xlabel("wake lateness [ms]")
    ax.set_title("wake lateness (lockstep and simulated runs wake on arrival: 0)")
    ax.set_ylabel("cycles")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_modes(logs: Sequence[tuple[str, Sequence[Mapping[str, Any]]]], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 3), constrained_layout=True)
    for label, cycles in logs:
        t = [c["t"] for c in cycles]
        level = [MODE_LEVELS.get(c["mode"], -1) for c in cycles]
        ax.step(t, level, where="post", label=label)
    ax.set_yticks(list(MODE_LEVELS.values()), list(MODE_LEVELS))
    ax.set_xlabel("t [s]")
    ax.set_title("controller mode")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    logs: Sequence[
        tuple[str, Sequence[Mapping[str, Any]], Sequence[Mapping[str, Any]], Sequence[tuple[float, float]]]
    ],
    out_dir: Path,
) -> dict[str, Path]:
    """``logs``: (label, cycles, frames, phases) per log. Writes figures, Markdown and JSON.

    ``frames``: the log's ``/can/frames`` or ``/mavlink/frames`` records (``frame_stats``).
    """
    if not any(cycles for _, cycles, _, _ in logs):
        raise UserError("no cycle records in the log(s): nothing to report")
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = [log_metrics(label, cycles, frames, phases) for label, cycles, frames, phases in logs]
    traces = [Trace.from_cycle_records(cycles, label) for label, cycles, _, _ in logs]
    files = {
        "fig3": plot_fig3(traces, out_dir / "fig3.png", title="fault, y, x2, u, s"),
        "lateness": plot_lateness([(lbl, c) for lbl, c, _, _ in logs], out_dir / "lateness.png"),
        "modes": plot_modes([(lbl, c) for lbl, c, _, _ in logs], out_dir / "modes.png"),
    }
    md = out_dir / "metrics.md"
    md.write_text(markdown(metrics))
    js = out_dir / "metrics.json"
    js.write_text(json.dumps(metrics, indent=2, default=float))
    files.update(markdown=md, json=js)
    return files
