"""metrics.md of ``hil report``: per log its verdict, criteria, counts, phase table, frames,
timing and events, from metrics.json's entries (``hil.diagnose.report.run_metrics``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from hil.diagnose.formats import EVENTS_SHOWN, counts_line, criterion_value, fmt, limit_text, verdict


def markdown(metrics: Sequence[Mapping[str, Any]]) -> str:
    out = ["# Run report", ""]
    for m in metrics:
        out += [f"## {m['label']}", ""]
        if "legend" in m:
            out += _markdown_verdict(m)
        out += [
            "| phase [s] | max abs y | RMS y | RMS fault-estimate error | TV(u) |",
            "|---|---|---|---|---|",
        ]
        for p in m["phases"]:
            out.append(
                f"| {p['start']:g}-{p['end']:g} | {fmt(p['max_abs_y'])} | {fmt(p['rms_y'])} | "
                f"{fmt(p['rms_fault_error'])} | {fmt(p['total_variation_u'], '.2f')} |"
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
        if "events" in m:
            out += _markdown_events(m)
    return "\n".join(out)


def _markdown_verdict(m: Mapping[str, Any]) -> list[str]:
    r, c = m["run"], m["counts"]
    out = [
        f"**{verdict(m['passed'], m['criteria_counts'])}** — {m['legend']}"
        + (f", controller {r['controller']}" if r.get("controller") else "")
        + (f", started {r['start']}" if r.get("start") else ""),
        "",
    ]
    if m["criteria"]:
        src = "the run's summary" if m["criteria_source"] == "summary" else "evaluated from the cycle records"
        out += [
            f"Criteria ({src}):",
            "",
            "| result | criterion | measured | limit | note |",
            "|---|---|---|---|---|",
        ]
        for cr in m["criteria"]:
            out.append(
                f"| {cr['status']} | {cr.get('criterion', cr.get('metric'))} | {criterion_value(cr)} | "
                f"{limit_text(cr)} | {cr.get('reason') or ''} |"
            )
        out += ["", f"{counts_line(m['criteria_counts'])}.", ""]
    else:
        out += ["Criteria: none (no summary criteria and no attached scenario).", ""]
    rej = ", ".join(f"{k} {v}" for k, v in c["rejected_by_reason"].items()) or "none"
    lost = "n/a (no summary)" if c["lost_frames"] is None else c["lost_frames"]
    out += [
        "| run count | value |",
        "|---|---|",
        f"| overruns (skipped cycles) | {c['overruns']} |",
        f"| SAFE cycles | {c['safe_cycles']} |",
        f"| lost frames | {lost} |",
        f"| rejected frames | {c['rejected_frames']} ({rej}) |",
        "",
        f"Counts from {'the run summary' if c['source'] == 'summary' else 'the log records'}; "
        f"SAFE stretches {len(m['safe_spans'])}, overrun marks {len(m['overrun_spans'])} "
        f"(from {c['overruns_marked_from']}); f' drawn {m['fault_rate'] or 'n/a'}.",
        "",
    ]
    return out


def _markdown_events(m: Mapping[str, Any]) -> list[str]:
    events = m["events"][:EVENTS_SHOWN]
    if not events:
        return ["Events: none.", ""]
    out = [f"Events ({m['events_total']}):", "", "| t [s] | kind | message |", "|---|---|---|"]
    for e in events:
        msg = e["message"].replace("|", "\\|")
        out.append(f"| {fmt(e['t'], '.3f')} | {e['kind']} | {msg} |")
    rest = m["events_total"] - len(events)
    if rest > 0:
        out.append(
            f"| | | ... and {rest} more ({', '.join(f'{k} {v}' for k, v in m['events_by_kind'].items())}) |"
        )
    out.append("")
    return out
