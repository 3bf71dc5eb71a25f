"""Diagnosis report of one or more logs: figures, the pass criteria, a per-phase metrics table,
run counts (overruns, SAFE cycles, lost and rejected frames), frame and timing statistics,
the events; as figures, Markdown, JSON and one self-contained HTML page (``hil.diagnose.html``).

Everything is read from the log itself (records, metadata, attachments, summary) so that a
report of a CI artefact says the same as the run did when it ended; what the log does not
hold (an unfinished log has no summary) is evaluated from its records and said so.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.diagnose.html import write_html
from hil.diagnose.markdown import markdown
from hil.diagnose.plots import (
    Drawn,
    FaultRate,
    RunMarks,
    Span,
    plot_fault_estimates,
    plot_lateness,
    plot_modes,
    plot_panels,
)
from hil.errors import UserError
from hil.log.stats import CycleTimings
from hil.log.windows import WholeRun
from hil.scenario.criteria import (
    NOT_REJECTED,
    CriteriaCounts,
    RunFigures,
    evaluate,
    phase_table,
    rejected_by_reason,
    status_of,
)
from hil.trace import Trace

if TYPE_CHECKING:
    from hil.scenario.config import Scenario
    from hil.scenario.faults import FaultProfile

MODE_LEVELS = {"INIT": 0, "RUN": 1, "SAFE": 2, "STOPPED": 3}
#: Cycle-record fields the report reads from every cycle (the plotted ones may be missing).
NEEDS = ("t", "stepped", "mode", "lateness", "compute", "state_age")
#: Events kept in metrics.json; metrics.md and report.html list the first ``EVENTS_SHOWN``
#: (``hil.diagnose.formats``) and count the rest.
EVENTS_JSON = 500
#: Keys of a summary's ``frames`` that are neither decoder counts nor refusals.
_FRAME_TOTALS = ("sent", "received", "babbling_onsets")
_OVERRUN_EVENT = re.compile(r"cycle (\d+)\b.*skipped (\d+) cycle")


@dataclass
class ReportLog:
    """One run to report on: its records and what the log says about it.

    ``label`` names the log (its file stem: metrics.json's ``label``); figures use the short
    ``legend`` made from ``metadata`` (``legends``). ``scenario``: the attached config, for
    the fault profile and, without a summary, the criteria. ``start_ns``: wall-clock start.
    """

    label: str
    cycles: Sequence[Mapping[str, Any]]
    frames: Sequence[Mapping[str, Any]] = ()
    phases: Sequence[tuple[float, float]] = ()
    metadata: Mapping[str, str] = field(default_factory=dict)
    events: Sequence[Mapping[str, Any]] = ()
    summary: Mapping[str, Any] | None = None
    scenario: Scenario | None = None
    start_ns: int | None = None


# ---------------------------------------------------------------------------------------
# frames and timing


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
    rx = [f for f in frames if f.get("direction") == "rx"]
    rejected = Counter(f["reject"] for f in rx if f.get("reject"))
    out: dict[str, Any] = {
        "transport": transport_of(frames),
        "received": len(rx),
        "sent": sum(1 for f in frames if f.get("direction") == "tx"),
        "accepted": len(rx) - sum(rejected.values()),
        "rejected": dict(sorted(rejected.items())),
    }
    if "mavlink" in out["transport"]:
        names = Counter((f.get("name") or "(no packet)", f.get("direction")) for f in frames if "id" not in f)
        out["messages"] = {
            name: {d: names[(name, d)] for d in ("rx", "tx") if names[(name, d)]}
            for name in sorted({n for n, _ in names})
        }
    return out


def timing_stats(cycles: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    return CycleTimings.of(cycles).summary()


# ---------------------------------------------------------------------------------------
# what the log says about the run: legend, marks, counts, criteria, events


def run_mode(metadata: Mapping[str, str], summary: Mapping[str, Any] | None = None) -> str:
    """``lockstep``, ``real time`` or ``sim`` from what ``hil.log.runlog`` wrote; "" if unknown."""
    if str(metadata.get("bus", "")).startswith("none") or (summary or {}).get("simulation"):
        return "sim"
    lockstep = metadata.get("lockstep")
    return {"True": "lockstep", "False": "real time"}.get(str(lockstep), "") if lockstep is not None else ""


def short_label(log: ReportLog) -> str:
    """``<scenario> · <bus> · <mode>`` from the log's metadata, the file stem where it says nothing.

    A legend of file names (``20250101-120000-paper_sec5_2-run``) says when, not what; the
    scenario, the bus and the mode are what tell two overlaid runs apart.
    """
    meta = log.metadata
    scenario = Path(meta["scenario"]).stem if meta.get("scenario") else ""
    mode = run_mode(meta, log.summary)
    parts = [scenario or log.label]
    if mode != "sim" and meta.get("bus"):
        parts.append(str(meta["bus"]))
    if mode:
        parts.append(mode)
    text = " · ".join(parts)
    return text + (" (unfinished)" if log.label.endswith("(unfinished)") and scenario else "")


def _controller(log: ReportLog) -> str:
    return str(log.metadata.get("controller") or (log.scenario.controller if log.scenario else ""))


def legends(logs: Sequence[ReportLog]) -> list[str]:
    """The short label of each log, made unique: the controller when that differs, then the
    run's start time, then the log's index (1-based) for whatever still collides."""
    out = [short_label(log) for log in logs]

    def widen(extra: Any) -> None:
        counts = Counter(out)
        for i, log in enumerate(logs):
            if counts[out[i]] > 1:
                more = extra(i, log)
                if more:
                    out[i] = f"{out[i]} · {more}"

    controllers = {_controller(log) for log in logs}
    if len(controllers) > 1:
        widen(lambda i, log: _controller(log))
    widen(
        lambda i, log: time.strftime("%H:%M:%S", time.localtime(log.start_ns / 1e9)) if log.start_ns else ""
    )
    widen(lambda i, log: f"#{i + 1}")
    return out


def log_start_ns(path: str | Path) -> int | None:
    """When the run's log was opened (ns since the epoch): its first attachment's create time,
    else its first message's log time; None if the head cannot be read.

    ``hil.log.runlog`` writes the attachments at once when a run starts, so this is the start
    even of an unfinished log; only the file's head is read.
    """
    from mcap.records import Attachment, Message
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as fh:
            for n, rec in enumerate(StreamReader(fh).records):
                if isinstance(rec, Attachment):
                    return int(rec.create_time or rec.log_time) or None
                if isinstance(rec, Message):
                    return int(rec.log_time) or None
                if n > 64:
                    return None
    except Exception:  # a damaged head: no start time, the legend falls back to the index
        return None
    return None


def cycle_period(cycles: Sequence[Mapping[str, Any]], scenario: Scenario | None = None) -> float:
    """The control period: the scenario's Ts, else the median t step per cycle number."""
    if scenario is not None:
        return float(scenario.ts)
    steps = [
        (b["t"] - a["t"]) / (b["cycle"] - a["cycle"])
        for a, b in itertools.pairwise(cycles)
        if a.get("cycle") is not None and b.get("cycle") is not None and b["cycle"] > a["cycle"]
    ]
    return float(np.median(steps)) if steps else 0.01


def safe_spans(cycles: Sequence[Mapping[str, Any]], ts: float) -> list[Span]:
    """Stretches of consecutive SAFE cycle records, each ``[t_first, t_last + Ts)``."""
    spans: list[Span] = []
    start: float | None = None
    last = 0.0
    n = 0
    for r in cycles:
        if r.get("mode") == "SAFE":
            if start is None:
                start, n = float(r["t"]), 0
            last, n = float(r["t"]), n + 1
        elif start is not None:
            spans.append(Span(start, last + ts, n))
            start = None
    if start is not None:
        spans.append(Span(start, last + ts, n))
    return spans


def overrun_spans(
    cycles: Sequence[Mapping[str, Any]], events: Sequence[Mapping[str, Any]], ts: float
) -> tuple[list[Span], str]:
    """The cycles overruns skipped, as spans, and where they were read from.

    From the ``overrun`` events (``cycle K woke ... skipped M cycle(s)``: cycles K..K+M-1)
    when the log has any; else from gaps in the cycle numbers (a split log missing a file
    has gaps that are not overruns, hence the events first).
    """
    numbered = [(int(r["cycle"]), float(r["t"])) for r in cycles if r.get("cycle") is not None]
    if not numbered:
        return [], "none"

    def t_of(k: int) -> float:
        # the last record before cycle k, plus whole periods
        before = [(c, t) for c, t in numbered if c < k]
        c, t = before[-1] if before else numbered[0]
        return t + (k - c) * ts

    spans = []
    for e in events:
        if e.get("kind") != "overrun":
            continue
        m = _OVERRUN_EVENT.search(str(e.get("message", "")))
        if m:
            k, skipped = int(m.group(1)), int(m.group(2))
            spans.append(Span(t_of(k), t_of(k) + skipped * ts, skipped))
    if spans:
        return spans, "events"
    for (a, ta), (b, _) in itertools.pairwise(numbered):
        if b - a > 1:
            spans.append(Span(ta + ts, ta + (b - a) * ts, b - a - 1))
    return spans, "cycle numbers"


def run_marks(log: ReportLog) -> tuple[RunMarks, str]:
    ts = cycle_period(log.cycles, log.scenario)
    overruns, source = overrun_spans(log.cycles, log.events, ts)
    return RunMarks(tuple(safe_spans(log.cycles, ts)), tuple(overruns)), source


def run_counts(log: ReportLog, marks: RunMarks, overrun_source: str) -> dict[str, Any]:
    """Overruns, SAFE cycles, lost and rejected frames (by reason): the summary's when the log
    has one (the counts the run was judged on), else counted from the records.

    Lost frames are found by the decoder from sequence-counter gaps and are in no record:
    without a summary they are unknown (None).
    """
    safe_records = sum(1 for r in log.cycles if r.get("mode") == "SAFE")
    summary = log.summary or {}
    timing = summary.get("timing") or {}
    frames = summary.get("frames")
    if isinstance(frames, Mapping) and timing:
        decoder = {
            k: int(v) for k, v in frames.items() if k not in _FRAME_TOTALS and isinstance(v, int | float)
        }
        by_reason = {k: v for k, v in sorted(rejected_by_reason(decoder).items()) if v}
        return {
            "source": "summary",
            "overruns": int(timing.get("overruns", 0)),
            "safe_cycles": int(timing.get("safe_cycles", safe_records)),
            "lost_frames": int(decoder.get("lost", 0)),
            "rejected_frames": sum(rejected_by_reason(decoder).values()),
            "rejected_by_reason": by_reason,
            "safe_cycles_in_records": safe_records,
            "overruns_marked": sum(s.cycles for s in marks.overruns),
            "overruns_marked_from": overrun_source,
        }
    counted = frame_stats(log.frames)["rejected"]
    by_reason = {k: v for k, v in counted.items() if k not in NOT_REJECTED}
    return {
        "source": "records",
        "overruns": sum(s.cycles for s in marks.overruns),
        "safe_cycles": safe_records,
        "lost_frames": None,
        "rejected_frames": sum(by_reason.values()),
        "rejected_by_reason": by_reason,
        "safe_cycles_in_records": safe_records,
        "overruns_marked": sum(s.cycles for s in marks.overruns),
        "overruns_marked_from": overrun_source,
    }


def criteria_results(
    log: ReportLog, counts: Mapping[str, Any]
) -> tuple[list[dict[str, Any]], bool | None, str]:
    """(criteria with ``status``, whether the run passed, where they come from).

    The summary's when the log has them: the verdict the run ended with, not a second
    opinion (a log from before a skipped criterion stopped counting as passed says passed
    where nothing was judged). Else evaluated from the cycle records with the attached
    scenario's criteria (``hil.scenario.criteria.evaluate``), with the counts above; a sim log's
    bus metrics, and windows beyond its records, skip as in ``hil sim``, and without a summary
    ``lost_frames`` cannot be judged. Passed: at least one judged, none failed.
    """
    summary = log.summary or {}
    if isinstance(summary.get("criteria"), list):
        rows = [{**c, "status": status_of(c)} for c in summary["criteria"]]
        passed = summary.get("passed")
        return (
            rows,
            bool(passed) if passed is not None else CriteriaCounts.of_statuses(r["status"] for r in rows).passes,
            "summary",
        )
    sc = log.scenario
    if sc is None:
        return [], None, "none"
    criteria = sc.criteria_for(_controller(log) or sc.controller)
    ts = float(sc.ts)
    figures, end = None, len(log.cycles) * ts
    if run_mode(log.metadata, log.summary) != "sim":
        figures = RunFigures(
            end=(len(log.cycles) + counts["overruns"]) * ts,
            overruns=counts["overruns"],
            safe_cycles=counts["safe_cycles"],
            lost_frames=counts["lost_frames"] or 0,
            rejected_frames=counts["rejected_frames"],
        )
    results = evaluate(WholeRun.of_records(log.cycles, log.label), criteria, figures, end=end)
    rows = []
    for r in results:
        row = r.as_dict()
        if counts["lost_frames"] is None and r.criterion.metric == "lost_frames" and figures is not None:
            row.update(
                value=float("nan"),
                passed=False,
                judged=False,
                skipped=True,
                reason="no run summary in the log: lost frames unknown",
            )
        rows.append({**row, "status": status_of(row)})
    stepped = any(c.get("stepped") for c in log.cycles)
    return rows, CriteriaCounts.of_statuses(r["status"] for r in rows).passes and stepped, "records"


def event_rows(
    events: Sequence[Mapping[str, Any]], cycles: Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """Each event with its run time ``t`` [s]: the event's own ``t`` where the log has it;
    else (logs before it) its clock time mapped through the cycles' (wake, t) pairs."""
    pairs = sorted(
        (float(c["wake"]), float(c["t"]))
        for c in cycles
        if c.get("wake") is not None and c.get("t") is not None
    )
    wakes = np.asarray([w for w, _ in pairs])
    ts = np.asarray([t for _, t in pairs])
    rows = []
    for e in events:
        clock = e.get("mono_time", e.get("time"))
        t = e.get("t")
        if t is None and clock is not None and wakes.size:
            t = float(np.interp(float(clock), wakes, ts))
        rows.append(
            {"t": t, "time": clock, "kind": str(e.get("kind", "")), "message": str(e.get("message", ""))}
        )
    return rows


# ---------------------------------------------------------------------------------------
# f' for the fhat panel


def profile_rate(profile: FaultProfile, t: np.ndarray) -> np.ndarray:
    """f'(t) of a piecewise profile, analytically; steps (impulses in f') count as 0."""
    out = np.zeros_like(t, dtype=float)
    for p in profile.pieces:
        on = (t >= p.start) & (t < p.end)
        if p.kind == "ramp":
            out[on] += p.slope
        elif p.kind == "sine":
            w = 2.0 * math.pi / p.period
            out[on] += p.amplitude * w * np.cos((t[on] - p.start) * w + p.phase)
    return out


def fault_rate(trace: Trace, scenario: Scenario | None) -> FaultRate | None:
    """f' from the attached scenario's fault profile (exact) when the log has it, else by
    central differences of the recorded f (a step then shows as a spike of height step/Ts)."""
    t = np.asarray(trace["t"], dtype=float)
    if t.size == 0:
        return None
    if scenario is not None:
        return FaultRate(t, profile_rate(scenario.fault, t), "analytic")
    f = np.asarray(trace["f"], dtype=float)
    ok = np.isfinite(f) & np.isfinite(t)
    if ok.sum() < 2:
        return None
    return FaultRate(t[ok], np.gradient(f[ok], t[ok]), "differences")


# ---------------------------------------------------------------------------------------
# metrics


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


def run_metrics(
    log: ReportLog, legend: str, marks: RunMarks, overrun_source: str, rate: FaultRate | None
) -> dict:
    """metrics.json's entry for one log: the table figures plus verdict, counts and events."""
    m = log_metrics(log.label, log.cycles, log.frames, log.phases)
    counts = run_counts(log, marks, overrun_source)
    criteria, passed, source = criteria_results(log, counts)
    events = event_rows(log.events, log.cycles)
    m.update(
        legend=legend,
        run={
            "scenario": log.metadata.get("scenario"),
            "bus": log.metadata.get("bus"),
            "mode": run_mode(log.metadata, log.summary),
            "controller": _controller(log) or None,
            "seed": log.metadata.get("seed"),
            "hil_version": log.metadata.get("hil_version"),
            "git_commit": log.metadata.get("git_commit"),
            "start": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(log.start_ns / 1e9))
            if log.start_ns
            else None,
        },
        passed=passed,
        criteria=criteria,
        criteria_counts=CriteriaCounts.of_statuses(c["status"] for c in criteria).as_dict(),
        criteria_source=source,
        counts=counts,
        safe_spans=[s.__dict__ for s in marks.safe],
        overrun_spans=[s.__dict__ for s in marks.overruns],
        fault_rate=rate.method if rate is not None else None,
        events=events[:EVENTS_JSON],
        events_total=len(events),
        events_by_kind=dict(sorted(Counter(e["kind"] for e in events).items())),
    )
    return m


# ---------------------------------------------------------------------------------------
# the whole report

LegacyLog = tuple[
    str, Sequence[Mapping[str, Any]], Sequence[Mapping[str, Any]], Sequence[tuple[float, float]]
]


@dataclass
class Report:
    """What ``make_report`` wrote: the files, metrics.json's entries, the figures as drawn."""

    files: dict[str, Path]
    metrics: list[dict[str, Any]]
    figures: dict[str, Drawn]


def make_report(logs: Sequence[ReportLog | LegacyLog], out_dir: Path) -> Report:
    """Write figures, metrics.md, metrics.json and report.html for ``logs`` into ``out_dir``.

    ``logs``: ``ReportLog``s, or (label, cycles, frames, phases) tuples (no metadata: file
    stems as legends, criteria unknown). ``frames``: the log's ``/can/frames`` or
    ``/mavlink/frames`` records (``frame_stats``).
    """
    runs = [log if isinstance(log, ReportLog) else ReportLog(*log) for log in logs]
    if not any(r.cycles for r in runs):
        raise UserError("no cycle records in the log(s): nothing to report")
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = legends(runs)
    marked = [run_marks(r) for r in runs]
    marks = [m for m, _ in marked]
    traces = [Trace.from_cycle_records(r.cycles, lbl) for r, lbl in zip(runs, labels)]
    rates = [fault_rate(tr, r.scenario) for tr, r in zip(traces, runs)]
    metrics = [
        run_metrics(r, lbl, m, src, rate) for r, lbl, (m, src), rate in zip(runs, labels, marked, rates)
    ]
    figures: dict[str, Drawn] = {
        "fig3": plot_panels(
            traces, out_dir / "fig3.png", title="fault and estimate, y, x2, u, s", marks=marks
        ),
        "fault": plot_fault_estimates(traces, rates, out_dir / "fault.png", marks=marks),
        "modes": plot_modes(
            [(lbl, r.cycles, m) for lbl, r, m in zip(labels, runs, marks)], out_dir / "modes.png", MODE_LEVELS
        ),
        "lateness": plot_lateness(
            [(lbl, r.cycles) for lbl, r in zip(labels, runs)], out_dir / "lateness.png"
        ),
    }
    files: dict[str, Path] = {name: d.path for name, d in figures.items()}
    md = out_dir / "metrics.md"
    md.write_text(markdown(metrics))
    js = out_dir / "metrics.json"
    js.write_text(json.dumps(metrics, indent=2, default=float))
    files.update(markdown=md, json=js, html=write_html(metrics, figures, out_dir / "report.html"))
    return Report(files, metrics, figures)


def write_report(logs: Sequence[ReportLog | LegacyLog], out_dir: Path) -> dict[str, Path]:
    """``make_report``'s files by name (what ``hil report`` prints)."""
    return make_report(logs, out_dir).files
