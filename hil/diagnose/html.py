"""``report.html``: the whole report as one self-contained page, for CI artefacts.

One file that opens anywhere, offline, from an artefact store that serves nothing else: the
figures are embedded as base64 PNG data URIs, the style is inline, there is no script and
no external resource (no CDN, font or image link). The numbers are metrics.json's, so the
page and the JSON never disagree.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.diagnose.formats import EVENTS_SHOWN, counts_line, criterion_value, fmt, limit_text, verdict
from hil.diagnose.plots import Drawn

STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 70em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }
th { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.PASS { background: #d7f5d7; color: #0a5d0a; font-weight: bold; }
.FAIL { background: #fad4d4; color: #8b0000; font-weight: bold; }
.SKIP { background: #eee; color: #555; }
.verdict { display: inline-block; padding: 0.1em 0.6em; border-radius: 0.3em; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
.meta { color: #555; font-size: 0.9em; }
"""

FIGURE_TITLES = {
    "fig3": "Fault and its estimate, y, x2, u, s (SAFE shaded, overruns in red)",
    "fault": "Fault estimate over f; fhat over f'",
    "modes": "Controller mode",
    "lateness": "Wake lateness",
}


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """``rows`` hold ready HTML cells (``<td ...>...</td>``)."""
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = "".join(f"<tr>{''.join(r)}</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _td(v: Any, cls: str = "") -> str:
    return f'<td class="{cls}">{_e(v)}</td>' if cls else f"<td>{_e(v)}</td>"


def embedded_image(path: Path, alt: str) -> str:
    """An ``<img>`` whose source is the PNG itself, base64-encoded (no file beside the page)."""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{data}">'


def _ms(v: Mapping[str, Any] | None, key: str) -> str:
    return "n/a" if v is None else f"{v[key] * 1e3:.3f}"


def _verdict(m: Mapping[str, Any]) -> tuple[str, str]:
    """A run's verdict and its CSS class (an unknown one greyed as a skip)."""
    v = verdict(m.get("passed"), m.get("criteria_counts"))
    return v, v if v != "n/a" else "SKIP"


def _run_section(m: Mapping[str, Any]) -> str:
    v, cls = _verdict(m)
    r, c = m["run"], m["counts"]
    parts = [
        f'<h2>{_e(m["legend"])} <span class="verdict {cls}">{_e(v)}</span></h2>',
        '<p class="meta">log '
        + _e(m["label"])
        + "".join(f", {_e(k)} {_e(r[k])}" for k in ("controller", "seed", "start", "hil_version") if r.get(k))
        + "</p>",
    ]
    src = "the run's summary" if m["criteria_source"] == "summary" else "evaluated from the cycle records"
    if m["criteria"]:
        rows = [
            [
                _td(cr["status"], cr["status"]),
                _td(cr.get("criterion", cr.get("metric"))),
                _td(criterion_value(cr), "num"),
                _td(limit_text(cr)),
                _td(cr.get("reason") or ""),
            ]
            for cr in m["criteria"]
        ]
        parts += [
            f"<h3>Criteria ({_e(src)})</h3>",
            _table(["result", "criterion", "measured", "limit", "note"], rows),
            f"<p>{_e(counts_line(m['criteria_counts']))}</p>",
        ]
    else:
        parts.append("<p>No criteria: the log has no summary criteria and no attached scenario.</p>")
    rej = ", ".join(f"{k} {n}" for k, n in c["rejected_by_reason"].items()) or "none"
    counts = [
        ("overruns (skipped cycles)", c["overruns"]),
        ("SAFE cycles", c["safe_cycles"]),
        ("lost frames", "n/a (no summary)" if c["lost_frames"] is None else c["lost_frames"]),
        ("rejected frames", f"{c['rejected_frames']} ({rej})"),
    ]
    parts += [
        f"<h3>Run counts (from {'the run summary' if c['source'] == 'summary' else 'the log records'})</h3>",
        _table(["count", "value"], [[_td(k), _td(n, "num")] for k, n in counts]),
    ]
    f = m["frames"]
    frej = ", ".join(f"{k} {n}" for k, n in f["rejected"].items()) or "none"
    parts += [
        f"<h3>Frames in the log ({_e(f['transport'])})</h3>",
        _table(
            ["received", "sent", "accepted", "rejected by reason"],
            [[_td(f["received"], "num"), _td(f["sent"], "num"), _td(f["accepted"], "num"), _td(frej)]],
        ),
    ]
    if f.get("messages"):
        rows = [
            [_td(n), _td(x.get("rx", 0), "num"), _td(x.get("tx", 0), "num")] for n, x in f["messages"].items()
        ]
        parts.append(_table(["MAVLink message", "received", "sent"], rows))
    phase_rows = [
        [
            _td(f"{p['start']:g}-{p['end']:g}"),
            _td(fmt(p["max_abs_y"]), "num"),
            _td(fmt(p["rms_y"]), "num"),
            _td(fmt(p["rms_fault_error"]), "num"),
            _td(fmt(p["total_variation_u"], ".2f"), "num"),
        ]
        for p in m["phases"]
    ]
    parts += [
        "<h3>Fault phases</h3>",
        _table(["phase [s]", "max |y|", "RMS y", "RMS fault-estimate error", "TV(u)"], phase_rows),
    ]
    t = m["timing"]
    timing_rows = [
        [
            _td(name),
            _td(_ms(t[key], "p50"), "num"),
            _td(_ms(t[key], "p99"), "num"),
            _td(_ms(t[key], "max"), "num"),
        ]
        for key, name in (
            ("lateness_s", "wake lateness"),
            ("compute_s", "compute"),
            ("state_age_s", "state age"),
        )
    ]
    parts += [
        f"<h3>Timing</h3><p>{t['cycles']} cycles, {t['stepped']} with a fresh state, {t['safe_cycles']} in SAFE.</p>",
        _table(["timing", "p50 [ms]", "p99 [ms]", "max [ms]"], timing_rows),
    ]
    events = m["events"][:EVENTS_SHOWN]
    parts.append(f"<h3>Events ({m['events_total']})</h3>")
    if events:
        rows = [
            [
                _td("n/a" if e["t"] is None or math.isnan(e["t"]) else f"{e['t']:.3f}", "num"),
                _td(e["kind"]),
                _td(e["message"]),
            ]
            for e in events
        ]
        rest = m["events_total"] - len(events)
        if rest > 0:
            by_kind = ", ".join(f"{k} {n}" for k, n in m["events_by_kind"].items())
            rows.append([_td(""), _td(""), _td(f"... and {rest} more (all events by kind: {by_kind})")])
        parts.append(_table(["t [s]", "kind", "message"], rows))
    else:
        parts.append("<p>none</p>")
    return "\n".join(parts)


def render_html(metrics: Sequence[Mapping[str, Any]], figures: Mapping[str, Drawn]) -> str:
    """The page as a string: an overview, the figures, then one section per log."""
    overview = _table(
        ["run", "result", "overruns", "SAFE cycles", "lost", "rejected"],
        [
            [
                _td(m["legend"]),
                _td(*_verdict(m)),
                _td(m["counts"]["overruns"], "num"),
                _td(m["counts"]["safe_cycles"], "num"),
                _td("n/a" if m["counts"]["lost_frames"] is None else m["counts"]["lost_frames"], "num"),
                _td(m["counts"]["rejected_frames"], "num"),
            ]
            for m in metrics
        ],
    )
    figs = "\n".join(
        f"<h3>{_e(FIGURE_TITLES.get(name, name))}</h3>\n{embedded_image(d.path, name)}"
        for name, d in figures.items()
    )
    sections = "\n<hr>\n".join(_run_section(m) for m in metrics)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        "<title>hil run report</title>"
        f"<style>{STYLE}</style></head><body>\n"
        f"<h1>Run report</h1>\n{overview}\n<h2>Figures</h2>\n{figs}\n<hr>\n{sections}\n</body></html>\n"
    )


def write_html(metrics: Sequence[Mapping[str, Any]], figures: Mapping[str, Drawn], path: Path) -> Path:
    path.write_text(render_html(metrics, figures), encoding="utf-8")
    return path
