"""``hil report``: verdicts, counts, marks, legends and the self-contained HTML page, each held
to the log it reports on (a lockstep run, and a real-time run with SAFE cycles and overruns)."""

from __future__ import annotations

import base64
import itertools
import json
import math
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.diagnose.formats import EVENTS_SHOWN
from hil.diagnose.replay import scenario_from_log
from hil.diagnose.report import ReportLog, fault_rate, log_start_ns, make_report, profile_rate
from hil.log.reader import LogContents, read_log
from hil.scenario.config import load_scenario
from hil.scenario.criteria import CriteriaCounts, evaluate, rejected_by_reason, rejected_count
from hil.trace import Trace
from tests.conftest import CONFIGS

SEC52 = CONFIGS / "paper_sec5_2.toml"
TIME_FIGURES = ("fig3", "fault", "modes")
#: Criteria a 4 s run can be judged on; safe_cycles <= 0 fails as the plant is paused.
SAFE_CRITERIA = """
[[criteria]]
metric = "max_abs_y"
start = 2.0
end = 4.0
max = 0.5

[[criteria]]
metric = "safe_cycles"
max = 0

[[criteria]]
metric = "overruns"
max = 100000

[[criteria]]
metric = "lost_frames"
max = 0

[[criteria]]
metric = "rejected_frames"
max = 0
"""


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lock") / "lockstep.mcap"
    assert main(["run", str(SEC52), "--bus", "virtual:report-test", "--lockstep", "--log", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def safe_log(tmp_path_factory) -> Path:
    """A real-time run whose plant stalls 0.3 s at step 120 (the controller goes SAFE on the
    stale states) and whose controller stalls 85 ms after cycle 250 (an overrun of >= 5 cycles)."""
    from hil.nodes.controller import ControllerNode
    from hil.nodes.plant import PlantNode

    d = tmp_path_factory.mktemp("safe")
    text = SEC52.read_text()
    config = d / "safe_demo.toml"
    config.write_text(text[: text.index("[[criteria]]")] + SAFE_CRITERIA)
    publish, cycle = PlantNode._publish, ControllerNode.cycle
    paused: list[bool] = []

    def stalled_publish(self, truth=True):
        if self.plant.k == 120 and not paused:
            paused.append(True)
            time.sleep(0.3)
        return publish(self, truth)

    def stalled_cycle(self, k, deadline, wake):
        out = cycle(self, k, deadline, wake)
        if k == 250:
            time.sleep(0.085)
        return out

    path = d / "safe.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(PlantNode, "_publish", stalled_publish)
        mp.setattr(ControllerNode, "cycle", stalled_cycle)
        assert (
            main(["run", str(config), "--bus", "virtual:report-safe", "--duration", "4", "--log", str(path)])
            == 1
        )
    return path


def _report(log: Path, out: Path) -> tuple[dict, str, str]:
    assert main(["report", str(log), "-o", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert len(data) == 1
    return data[0], (out / "metrics.md").read_text(), (out / "report.html").read_text()


def _report_log(log: Path, contents: LogContents | None = None, **changes) -> ReportLog:
    """What ``hil report`` builds from one log, for ``make_report`` (``changes`` replace fields)."""
    c = contents or read_log(log)
    sc = scenario_from_log(c.attachments, log)
    fields = dict(
        label=log.stem,
        cycles=c.cycles,
        frames=c.frames + c.mavlink,
        phases=sc.fault.phases(sc.duration),
        metadata=c.metadata,
        events=c.events,
        summary=c.summary,
        scenario=sc,
        start_ns=log_start_ns(log),
    )
    fields.update(changes)
    return ReportLog(**fields)


def _check_self_contained(page: str, figures: int) -> list[bytes]:
    """No external resource at all; ``figures`` images, each a PNG in a data URI."""
    assert "http://" not in page and "https://" not in page
    assert not re.search(r"""(src|href)\s*=\s*["']?(?!data:)[a-z]+:""", page, re.I)
    assert "<script" not in page.lower() and "<link" not in page.lower()
    srcs = re.findall(r'<img [^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(srcs) == page.count("<img ") == figures
    pngs = [base64.b64decode(s) for s in srcs]
    assert all(p[:8] == b"\x89PNG\r\n\x1a\n" and len(p) > 8_000 for p in pngs)
    return pngs


def _check_criteria(data: dict, summary: dict) -> None:
    assert data["criteria_source"] == "summary"
    assert [(c["criterion"], c["passed"], c["skipped"]) for c in data["criteria"]] == [
        (c["criterion"], c["passed"], c["skipped"]) for c in summary["criteria"]
    ]
    assert data["passed"] is summary["passed"]
    assert data["criteria_counts"] == summary["criteria_counts"]


def _check_counts(data: dict, contents: LogContents) -> None:
    s = contents.summary
    counts = data["counts"]
    assert counts["source"] == "summary"
    assert counts["overruns"] == s["timing"]["overruns"]
    assert counts["safe_cycles"] == s["timing"]["safe_cycles"]
    assert counts["safe_cycles"] == sum(1 for c in contents.cycles if c.get("mode") == "SAFE")
    assert counts["lost_frames"] == s["frames"]["lost"]
    decoder = {k: v for k, v in s["frames"].items() if k not in ("sent", "received", "babbling_onsets")}
    assert counts["rejected_frames"] == rejected_count(decoder)
    assert counts["rejected_by_reason"] == {k: v for k, v in rejected_by_reason(decoder).items() if v}
    judged = {c["metric"]: c["value"] for c in s["criteria"] if not c["skipped"]}
    for metric in ("overruns", "safe_cycles", "lost_frames", "rejected_frames"):
        if metric in judged:  # what the run was judged on
            assert counts[metric] == judged[metric], metric
    assert data["events_total"] == len(contents.events)


def test_report_of_a_lockstep_run_says_pass_with_the_summarys_criteria_and_counts(lockstep_log, tmp_path):
    data, md, page = _report(lockstep_log, tmp_path / "rep")
    contents = read_log(lockstep_log)
    _check_criteria(data, contents.summary)
    assert data["passed"] is True and len(data["criteria"]) == 6
    assert all(c["status"] == "PASS" for c in data["criteria"])
    assert data["criteria_counts"] == {"total": 6, "judged": 6, "passed": 6, "failed": 0, "not_judged": 0}
    assert "\n6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged.\n" in md
    assert "<p>6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged</p>" in page
    _check_counts(data, contents)
    assert data["counts"]["overruns"] == 0 and data["counts"]["safe_cycles"] == 0
    assert data["safe_spans"] == [] and data["overrun_spans"] == []
    assert data["legend"] == "paper_sec5_2 · virtual:report-test · lockstep"
    assert data["run"]["mode"] == "lockstep" and data["run"]["controller"] == "anneftcs"
    assert data["fault_rate"] == "analytic"
    # metrics.md: the verdict, every criterion, the counts, the events
    assert "**PASS** — paper_sec5_2 · virtual:report-test · lockstep" in md
    assert md.count("| PASS | ") == 6 and "| FAIL |" not in md
    assert "| overruns (skipped cycles) | 0 |" in md and "| SAFE cycles | 0 |" in md
    assert "| lost frames | 0 |" in md and "| rejected frames | 0 (none) |" in md
    assert f"Events ({len(contents.events)}):" in md and "INIT -> RUN: first plant state" in md
    # report.html: one page, four figures in it, the verdicts coloured
    _check_self_contained(page, 4)
    assert page.count('<td class="PASS">PASS</td>') == 6 + 1  # six criteria, the overview
    assert 'class="verdict PASS">PASS<' in page and ">FAIL<" not in page
    assert "INIT -&gt; RUN: first plant state" in page


@pytest.mark.timing
def test_report_of_a_run_with_safe_cycles_and_overruns_shades_and_counts_them(safe_log, tmp_path):
    contents = read_log(safe_log)
    data, md, page = _report(safe_log, tmp_path / "rep")
    _check_criteria(data, contents.summary)
    status = {c["metric"]: c["status"] for c in data["criteria"]}
    assert status == {
        "max_abs_y": "PASS",
        "safe_cycles": "FAIL",
        "overruns": "PASS",
        "lost_frames": "PASS",
        "rejected_frames": "PASS",
    }
    assert data["passed"] is False
    _check_counts(data, contents)
    safe = [c for c in contents.cycles if c.get("mode") == "SAFE"]
    assert len(safe) >= 20 and data["counts"]["safe_cycles"] == len(safe)
    skipped = sum(b["cycle"] - a["cycle"] - 1 for a, b in itertools.pairwise(contents.cycles))
    assert data["counts"]["overruns"] == skipped >= 5
    assert data["legend"] == "safe_demo · virtual:report-safe · real time"
    assert "**FAIL** — safe_demo" in md and "| FAIL | safe_cycles <= 0 | " in md
    assert f"| SAFE cycles | {len(safe)} |" in md and f"| overruns (skipped cycles) | {skipped} |" in md
    _check_self_contained(page, 4)
    assert '<td class="FAIL">FAIL</td>' in page and 'class="verdict FAIL">FAIL<' in page
    assert page.count('<td class="PASS">PASS</td>') == 4

    # the figures: what each time plot shaded is the log's SAFE stretches and skipped cycles
    rep = make_report([_report_log(safe_log, contents)], tmp_path / "again")
    label = data["legend"]
    ts = 0.01
    for name in TIME_FIGURES:
        drawn = rep.figures[name]
        assert label in drawn.legend and "SAFE" in drawn.legend
        assert "overrun (skipped cycles)" in drawn.legend
        spans, overruns = drawn.safe[label], drawn.overruns[label]
        assert sum(s.cycles for s in spans) == len(safe)
        assert [s.__dict__ for s in spans] == data["safe_spans"]
        for c in contents.cycles:
            inside = any(s.start - 1e-9 <= c["t"] < s.end - 1e-9 for s in spans)
            assert inside == (c.get("mode") == "SAFE"), c
            assert not any(o.start + 1e-9 < c["t"] < o.end - 1e-9 for o in overruns), c  # skipped: no record
        first_safe = [b for a, b in itertools.pairwise(contents.cycles) if b["mode"] == "SAFE" != a["mode"]]
        assert [s.start for s in spans] == [c["t"] for c in first_safe]
        assert sum(o.cycles for o in overruns) == skipped
        assert sum(round((o.end - o.start) / ts) for o in overruns) == skipped
    assert rep.figures["fig3"].time_axes == 5 and rep.figures["fault"].time_axes == 2


@pytest.mark.timing
def test_legends_are_short_and_made_unique_when_two_runs_collide(lockstep_log, safe_log, tmp_path):
    out = tmp_path / "three"
    copy = tmp_path / "copy.mcap"
    shutil.copy(lockstep_log, copy)
    assert main(["report", str(lockstep_log), str(safe_log), str(copy), "-o", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())
    short = "paper_sec5_2 · virtual:report-test · lockstep"
    start = time.strftime("%H:%M:%S", time.localtime(log_start_ns(lockstep_log) / 1e9))
    # the same run twice: the same start time too, so the index tells them apart
    assert [d["legend"] for d in data] == [
        f"{short} · {start} · #1",
        "safe_demo · virtual:report-safe · real time",
        f"{short} · {start} · #3",
    ]
    assert [d["label"] for d in data] == ["lockstep", "safe", "copy"]  # the files, as before
    rep = make_report([_report_log(p) for p in (lockstep_log, safe_log)], tmp_path / "two")
    for name in (*TIME_FIGURES, "lateness"):
        runs = [
            t
            for t in rep.figures[name].legend
            if not t.startswith(("SAFE", "overrun", "f(t)", "f (recorded)", "fault estimate"))
        ]
        assert runs[:2] == [short, "safe_demo · virtual:report-safe · real time"], name
        assert not any(".mcap" in t or t in ("lockstep", "safe") for t in rep.figures[name].legend)
    page = (tmp_path / "two" / "report.html").read_text()
    _check_self_contained(page, 4)


def test_without_summary_criteria_are_evaluated_from_the_records_and_agree(lockstep_log, tmp_path):
    contents = read_log(lockstep_log)
    rep = make_report([_report_log(lockstep_log, contents, summary=None)], tmp_path / "nosum")
    m = rep.metrics[0]
    assert m["criteria_source"] == "records" and m["counts"]["source"] == "records"
    assert [(c["criterion"], c["passed"]) for c in m["criteria"]] == [
        (c["criterion"], c["passed"]) for c in contents.summary["criteria"]
    ]
    for mine, theirs in zip(m["criteria"], contents.summary["criteria"], strict=True):
        assert mine["value"] == pytest.approx(theirs["value"], rel=1e-9, abs=1e-12)
    assert m["passed"] is True and m["counts"]["lost_frames"] is None
    assert m["counts"]["overruns"] == 0 and m["counts"]["rejected_frames"] == 0
    assert "| lost frames | n/a (no summary) |" in (tmp_path / "nosum" / "metrics.md").read_text()


def test_sim_log_criteria_are_evaluated_as_hil_sim_does(tmp_path):
    log = tmp_path / "sim.mcap"
    assert main(["sim", str(SEC52), "--log", str(log)]) == 0
    data, _md, page = _report(log, tmp_path / "rep")
    sc = load_scenario(SEC52)
    expected = evaluate(Trace.from_cycle_records(read_log(log).cycles, "sim"), sc.criteria_for("anneftcs"))
    assert data["criteria_source"] == "records" and data["legend"] == "paper_sec5_2 · sim"
    assert [(c["criterion"], c["status"]) for c in data["criteria"]] == [
        (r.criterion.describe(), r.status) for r in expected
    ]
    assert data["passed"] is CriteriaCounts.of(expected).passes is True
    assert data["criteria_counts"] == CriteriaCounts.of(expected).as_dict()
    _check_self_contained(page, 4)


def test_events_are_listed_with_run_time_and_capped_with_a_count_of_the_rest(lockstep_log, tmp_path):
    contents = read_log(lockstep_log)
    wake0 = contents.cycles[0]["wake"]
    events = [
        {"time": wake0 + i * 0.001, "kind": "overrun" if i % 2 else "note", "message": f"e{i}"}
        for i in range(120)
    ]
    rep = make_report([_report_log(lockstep_log, contents, events=events)], tmp_path / "ev")
    m = rep.metrics[0]
    assert m["events_total"] == 120 and m["events_by_kind"] == {"note": 60, "overrun": 60}
    assert m["events"][0]["t"] == contents.cycles[0]["t"]
    md = (tmp_path / "ev" / "metrics.md").read_text()
    page = (tmp_path / "ev" / "report.html").read_text()
    assert f"| e{EVENTS_SHOWN - 1} |" in md and f"e{EVENTS_SHOWN} |" not in md
    assert f"... and {120 - EVENTS_SHOWN} more (note 60, overrun 60)" in md
    assert f"... and {120 - EVENTS_SHOWN} more" in page and page.count("<td>note</td>") == EVENTS_SHOWN // 2


def test_fhat_is_drawn_over_the_analytic_fault_rate_else_over_differences(lockstep_log, tmp_path):
    sc = load_scenario(SEC52)
    t = [5.0, 15.0, 22.5, 25.0]
    rate = profile_rate(sc.fault, np.asarray(t))
    w = 2 * math.pi / 10.0
    assert list(rate) == pytest.approx([0.0, 0.0, w * math.cos(w * 2.5), w * math.cos(w * 5.0)])
    rep = make_report([_report_log(lockstep_log, scenario=None)], tmp_path / "diff")
    assert rep.metrics[0]["fault_rate"] == "differences"
    tr = Trace.from_cycle_records(read_log(lockstep_log).cycles, "x")
    diff, exact = fault_rate(tr, None), fault_rate(tr, sc)
    assert diff.method == "differences" and exact.method == "analytic"
    smooth = (tr["t"] > 20.05) & (tr["t"] < 29.95)  # away from the steps at 10 s and 20 s
    assert np.abs(diff.value[smooth] - exact.value[smooth]).max() < 1e-3
