"""Long runs: streaming statistics and window figures, bounded memory, split logs."""

from __future__ import annotations

import json
import math
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.links.can.bus import parse_bus_spec
from hil.links.can.codec import DEFAULT_DBC, Encoder
from hil.log.reader import read_log
from hil.log.recorder import Recorder
from hil.log.sets import parse_log_split, segment_path
from hil.log.stats import Distribution
from hil.log.windows import CycleWindows, WholeRun, in_window
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions
from hil.nodes.runner import run_hil
from hil.scenario.config import METRICS, Criterion
from hil.scenario.criteria import judged_windows, phase_table
from hil.sim.simulate import simulate
from hil.trace import Trace
from tests.conftest import CONFIGS
from tests.fakes import FakeClock, ScriptedPlantPort

SEC52 = CONFIGS / "paper_sec5_2.toml"
TIMINGS = ("lateness", "compute", "state_age")


# --------------------------------------------------------------------------------------
# streaming percentiles


def assert_within_one_bucket(d: Distribution, values: np.ndarray) -> None:
    for p in (50, 99):
        exact = float(np.percentile(values, p))
        assert abs(d.percentile(p) - exact) <= d.bucket_width(exact), (p, d.percentile(p), exact)
    assert d.max == values.max() and d.min == values.min() and d.count == values.size
    assert d.mean == pytest.approx(values.mean(), rel=1e-12)


@pytest.mark.parametrize(
    "draw",
    [
        lambda rng: rng.exponential(2e-4, 50_000),  # lateness-like: many small, a long tail
        lambda rng: rng.lognormal(-9.0, 1.5, 20_000),  # compute-like: spans four decades
        lambda rng: 0.0025 + rng.uniform(0, 0.01, 10_000),  # state age: Ts-wide
        lambda rng: rng.integers(0, 5000, 3_000) * 1e-9,  # a few microseconds: exact buckets
        lambda rng: np.concatenate([np.zeros(990), rng.uniform(0.001, 0.5, 10)]),  # mostly 0
        lambda rng: np.array([0.001, 0.002]),
    ],
)
def test_streaming_percentiles_agree_with_numpy_within_one_histogram_bucket(draw):
    values = draw(np.random.default_rng(8))
    d = Distribution()
    for v in values:
        d.add(float(v))
    assert_within_one_bucket(d, values)


def test_a_bucket_is_at_most_a_thousandth_of_its_value_wide_and_exact_below_2_us():
    d = Distribution()
    assert d.bucket_width(1.5e-6) == 1e-9
    for v in (1e-5, 1e-3, 0.1, 10.0, 3600.0):
        assert d.bucket_width(v) <= v / 1000


def test_a_distribution_keeps_its_size_however_many_samples():
    d = Distribution()
    d.add(0.001)
    size = len(d._hist.counts)
    for v in np.random.default_rng(1).exponential(1e-3, 100_000):
        d.add(float(v))
    assert len(d._hist.counts) == size == d._hist.counts_len and d.count == 100_001


def test_merged_distributions_equal_one_of_all_samples():
    rng = np.random.default_rng(3)
    a, b = rng.exponential(1e-3, 5000), rng.exponential(5e-3, 3000)
    merged = Distribution.of(a)
    merged.merge(Distribution.of(b))
    whole = Distribution.of(np.concatenate([a, b]))
    assert merged.summary() == pytest.approx(whole.summary(), rel=1e-12)


def test_no_samples_give_none_and_nan():
    d = Distribution.of([None, math.nan])
    assert d.summary() is None and math.isnan(d.percentile(99)) and d.describe_ms() == "n/a"


def test_samples_over_a_threshold_are_counted_as_numpy_counts_them_within_one_bucket():
    values = np.random.default_rng(3).exponential(0.002, 5000)
    d = Distribution.of(values)
    for threshold in (0.0, 0.0005, 0.005, 0.0123):
        exact = int((values > threshold).sum())
        near = int((np.abs(values - threshold) <= d.bucket_width(threshold)).sum())  # the one bucket
        assert abs(d.count_over(threshold) - exact) <= near
    assert d.count_over(-1.0) == 5000 and d.count_over(d.max) == 0 and Distribution().count_over(0.0) == 0
    assert Distribution.of([0.001, 0.004, 0.006, 0.012]).describe_wakes(0.01).endswith("ms; 2 over Ts/2")


@pytest.fixture(scope="module")
def realtime_run(sec52):
    """A 2 s real-time run over the virtual bus: its stats and every cycle record."""
    records: list[dict] = []
    outcome, _ = run_hil(
        sec52, parse_bus_spec("virtual:long-rt"), False, 2.0, hooks={"on_cycle": records.append}
    )
    return outcome, records


@pytest.mark.timing
def test_the_run_summary_timings_agree_with_numpy_over_the_recorded_cycles(realtime_run):
    outcome, records = realtime_run
    assert len(records) >= 150
    for name in TIMINGS:
        values = np.array([r[name] for r in records if r[name] is not None])
        assert_within_one_bucket(getattr(outcome.stats, name), values)


# --------------------------------------------------------------------------------------
# streaming window figures


def scripted_records(sc) -> list[dict]:
    """Cycle records of a whole Sec. 5.2 run, roughened: cycles without a state, SAFE ones,
    a state of unknown age, a fault estimate with no fault truth, random lateness."""
    records: list[dict] = []
    simulate(sc, on_cycle=records.append)
    rng = np.random.default_rng(5)
    out = []
    for r in records:
        r = dict(r, lateness=float(rng.exponential(2e-4)), state_age=float(rng.uniform(0, 0.02)))
        k = r["cycle"]
        if k % 97 == 3:
            r.update(stepped=False, x1=None, x2=None)
        if 1200 <= k < 1260:
            r["mode"] = "SAFE"
        if k % 501 == 7:
            r["state_age"] = None
        out.append(r)
    return out


def reference(records: list[dict], start: float | None, end: float | None, name: str) -> float:
    """The figure computed plainly with numpy from the full trace (the pre-streaming way)."""
    tr = Trace.from_cycle_records(records, "")
    m = in_window(tr["t"], start, end)
    y, err = tr["x1"][m], tr["fault_estimate"][m] - tr["f"][m]
    picked = [r for r in records if in_window(np.array([r["t"]]), start, end)[0]]
    ages = [r["state_age"] for r in picked if r["state_age"] is not None]
    return {
        "max_abs_y": lambda: np.max(np.abs(y)),
        "rms_y": lambda: np.sqrt(np.mean(y * y)),
        "max_abs_x2": lambda: np.max(np.abs(tr["x2"][m])),
        "max_abs_fault_error": lambda: np.max(np.abs(err)),
        "rms_fault_error": lambda: np.sqrt(np.mean(err * err)),
        "total_variation_u": lambda: np.sum(np.abs(np.diff(tr["u"][m]))),
        "safe_cycles": lambda: sum(r["mode"] == "SAFE" for r in picked),
        "max_state_age": lambda: max(ages),
        "wake_lateness_p99": lambda: np.percentile([r["lateness"] for r in picked], 99),
    }[name]()


WINDOWS = [(0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (11.95, 12.65), (None, 15.0), (25.0, None), (None, None)]
SUMS = ("rms_y", "rms_fault_error", "total_variation_u")


@pytest.mark.parametrize("batch", [1, 7, 128, 10_000])
def test_streaming_window_figures_equal_the_full_trace_figures(sec52, batch):
    records = scripted_records(sec52)
    windows = CycleWindows(WINDOWS, lateness=WINDOWS, batch=batch)
    for r in records:
        windows.add(r)
    whole = WholeRun.of_records(records)
    for start, end in WINDOWS:
        streamed, full = windows.window(start, end), whole.window(start, end)
        for name in METRICS:
            if name in ("overruns", "lost_frames", "rejected_frames"):
                continue
            exact = float(reference(records, start, end, name))
            got = streamed.value(name)
            if name == "wake_lateness_p99":
                assert abs(got - exact) <= streamed.lateness.bucket_width(exact)
                assert got == full.value(name)
            elif name in SUMS:
                assert got == pytest.approx(exact, rel=1e-12, abs=0) and got == pytest.approx(
                    full.value(name), rel=1e-12
                )
            else:  # maxima and counts: bit for bit
                assert got == exact == full.value(name), (name, start, end)


def test_a_window_of_one_batch_is_bit_identical_to_numpy_over_the_whole_trace(sec52):
    trace = simulate(sec52)
    phases = sec52.fault.phases(sec52.duration)
    for row, (a, b) in zip(phase_table(trace, phases), phases, strict=True):
        m = in_window(trace["t"], a, b)
        err = trace["fault_estimate"][m] - trace["f"][m]
        assert row.max_abs_y == np.max(np.abs(trace["x1"][m]))
        assert row.rms_y == np.sqrt(np.mean(trace["x1"][m] ** 2))
        assert row.rms_fault_error == np.sqrt(np.mean(err * err))
        assert row.total_variation_u == np.sum(np.abs(np.diff(trace["u"][m])))


def test_the_lockstep_summary_from_streamed_windows_equals_the_one_from_the_kept_trace(sec52):
    sc = replace(
        sec52,
        criteria=(
            Criterion("max_abs_y", 2.0, 3.0, max=0.05),
            Criterion("rms_fault_error", 1.0, 4.0, max=1.0),
            Criterion("wake_lateness_p99", None, None, max=1.0),
        ),
    )
    outcome, _ = run_hil(sc, parse_bus_spec("virtual:long-sum"), True, 4.0, keep_trace=True)
    whole = WholeRun(outcome.trace)
    phases = sc.fault.phases(sc.duration)
    for s, w in zip(phase_table(outcome.windows, phases), phase_table(whole, phases), strict=True):
        np.testing.assert_array_equal(s.max_abs_y, w.max_abs_y)  # NaN for a phase past the run's end
        for name in SUMS:
            np.testing.assert_allclose(getattr(s, name), getattr(w, name), rtol=1e-12)
    windows, lateness = judged_windows(sc, sc.controller)
    assert set(lateness) == {(None, None)} and {(2.0, 3.0), (1.0, 4.0)} <= set(windows)


# --------------------------------------------------------------------------------------
# bounded memory


class ForgetfulPort(ScriptedPlantPort):
    """The scripted plant, without the list of everything sent (it would grow, not the node),
    and with one encoder (a new one per frame is a reference cycle the node's disabled
    garbage collector would leave)."""

    encoder = Encoder()

    def send(self, value):
        return self.encoder.encode(value)

    def resend(self, frame) -> None:
        """Dropped."""


def test_an_unbounded_run_keeps_o1_cycle_records_and_memory_over_5000_more_cycles(sec52):
    clock = FakeClock()
    port = ForgetfulPort(clock, 0.01, lambda k: (0.5 * math.exp(-k / 500), 0.0))
    windows = CycleWindows(*judged_windows(sec52, sec52.controller))
    node = ControllerNode(
        sec52.build_controller(), port, ControllerOptions(ts=0.01, cycles=None), clock=clock
    )
    held, sizes = {"max": 0}, {}
    # Memory at cycles 2048 and 7168 (after warm-up), where a batch has just been added.
    marks = (2047, 7167)

    def on_cycle(rec):
        windows.add(rec)
        held["max"] = max(held["max"], windows.retained)
        if rec["cycle"] in marks:
            sizes[rec["cycle"]] = sum(s.size for s in tracemalloc.take_snapshot().traces)
        if rec["cycle"] == marks[-1]:
            node.stop.set()

    node.on_cycle = on_cycle
    tracemalloc.start()
    try:
        stats = node.run()
    finally:
        tracemalloc.stop()
    assert stats.cycles == 7168 and stats.stepped >= 7167
    assert held["max"] == 127  # records waiting for the next batch: never more
    assert all(len(getattr(stats, n)._hist.counts) == stats.lateness._hist.counts_len for n in TIMINGS)
    assert sizes[7167] - sizes[2047] < 16_000, sizes  # bytes allocated and still held, all of Python


def test_a_run_keeps_no_trace_unless_asked(sec52):
    outcome, _ = run_hil(sec52, parse_bus_spec("virtual:long-notrace"), True, 0.5)
    assert outcome.trace is None and outcome.windows.retained == 0 and outcome.stats.cycles == 50


# --------------------------------------------------------------------------------------
# split logs


@pytest.mark.parametrize(
    ("text", "seconds", "size"),
    [("30s", 30.0, None), ("15m", 900.0, None), ("1h", 3600.0, None), ("0.5s", 0.5, None),
     ("100MB", None, 100_000_000), ("512kB", None, 512_000), ("1GiB", None, 2**30)],
)  # fmt: skip
def test_log_split_takes_a_duration_or_a_size(text, seconds, size):
    split = parse_log_split(text)
    assert (split.seconds, split.size) == (seconds, size)
    if seconds is not None:
        assert split.cycles(0.01) == round(seconds * 100)


@pytest.mark.parametrize("bad", ["15x", "0s", "-1m", "m", "10", ""])
def test_a_bad_log_split_is_one_line_and_exit_2(capsys, tmp_path, bad):
    assert main(["run", str(SEC52), "--bus", "virtual", "--lockstep", "--log", str(tmp_path / "x.mcap"),
                 f"--log-split={bad}"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert (
        err
        == f"hil: error: --log-split '{bad}': expected a duration like 30s, 15m, 1h or a size like 100MB\n"
    )
    assert not list(tmp_path.iterdir())


def test_log_split_without_a_log_is_refused(capsys):
    assert main(["run", str(SEC52), "--bus", "virtual", "--lockstep", "--no-log", "--log-split", "1m"]) == 2
    assert capsys.readouterr().err == "hil: error: --log-split splits the log: it cannot go with --no-log\n"


def cycle_record(k: int) -> dict:
    return {"cycle": k, "t": k * 0.01, "u": k * 0.5, "mode": "RUN", "stepped": True}


def frame(k: int) -> dict:
    return {"timestamp": k * 0.01, "id": 0x100, "dlc": 8, "data": "ab" * 8, "direction": "rx",
            "kind": "plant_state", "reject": None}  # fmt: skip


def write_split(tmp_path: Path, n: int, **split) -> Recorder:
    rec = Recorder(tmp_path / "unit.mcap", attachments={"config.toml": b"seed = 1\n", "hil.dbc": b"VERSION"},
                   metadata={"seed": "1"}, chunk_size=2048, **split)  # fmt: skip
    k = 0
    while k < n:
        rec.frame(frame(k))
        rec.cycle(cycle_record(k))
        k += 1 if k != 500 else 7  # an overrun skips cycle numbers, across a boundary
    rec.close({"passed": True})
    return rec


def check_set(paths: list[Path], expected_cycles: list[int]) -> list:
    logs = [read_log(p) for p in paths]
    run_ids = {log.metadata["run_id"] for log in logs}
    assert len(run_ids) == 1
    cycles = []
    for i, log in enumerate(logs, start=1):
        assert log.complete and log.warning is None
        assert set(log.attachments) >= {"config.toml", "hil.dbc"}
        assert log.metadata["segment"] == str(i)
        seg = log.summary["log_segment"]
        assert (seg["index"], seg["last"], seg["run_id"]) == (i, i == len(logs), log.metadata["run_id"])
        assert log.summary["log_counts"]["/hil/cycle"] == len(log.cycles)
        assert log.summary["log_segment_timing"]["cycles"] == len(log.cycles)  # the file's summary so far
        if log.cycles:
            assert (seg["first_cycle"], seg["last_cycle"]) == (
                log.cycles[0]["cycle"],
                log.cycles[-1]["cycle"],
            )
        after = int(log.metadata["after_cycle"])
        assert after == (cycles[-1]["cycle"] if cycles else -1)
        cycles += log.cycles
    assert [c["cycle"] for c in cycles] == expected_cycles  # every cycle once, in order
    return logs


EXPECTED = [k for k in range(2000) if not 500 < k < 507]


def test_a_recorder_at_a_small_size_limit_writes_whole_files_that_concatenate_exactly(tmp_path):
    rec = write_split(tmp_path, 2000, split_bytes=8000)
    assert rec.paths == [segment_path(tmp_path / "unit.mcap", i) for i in range(1, len(rec.paths) + 1)]
    assert len(rec.paths) >= 4 and not (tmp_path / "unit.mcap").exists()
    logs = check_set(rec.paths, EXPECTED)
    assert logs[-1].summary["passed"] is True and "passed" not in logs[0].summary
    assert sum(len(log.frames) for log in logs) == len(EXPECTED)
    # the limit holds up to one chunk and the summary section (with every schema again: ~5 KB)
    assert all(p.stat().st_size < 8000 + 2 * 2048 + 6000 for p in rec.paths[:-1])


def test_a_recorder_split_on_cycles_cuts_at_multiples_of_the_cycle_count(tmp_path):
    rec = write_split(tmp_path, 2000, split_cycles=300)
    logs = check_set(rec.paths, EXPECTED)
    firsts = [log.cycles[0]["cycle"] for log in logs if log.cycles]
    assert firsts == [0, 300, 600, 900, 1200, 1500, 1800]
    assert len(logs) == 7 and rec.describe() == f"{rec.paths[0]} .. {rec.paths[-1]} (7 files)"


@pytest.fixture(scope="module")
def split_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("split")
    base = d / "base.mcap"
    code = main(["run", str(SEC52), "--bus", "virtual:long-split", "--lockstep", "--duration", "3",
                 "--log-split", "1s", "--log", str(base), "--allow-skip"])  # fmt: skip
    assert code == 0
    return base


def test_hil_run_with_log_split_writes_self_contained_files_whose_cycles_concatenate(split_run):
    paths = sorted(split_run.parent.glob("base-*.mcap"))
    # 100 cycles per second of run; the last file holds what came after cycle 299
    assert [p.name for p in paths] == [f"base-{i:04d}.mcap" for i in range(1, 5)]
    logs = check_set(paths, list(range(300)))
    for log in logs:
        assert log.attachments["config.toml"] == SEC52.read_bytes()
        assert log.attachments["hil.dbc"] == DEFAULT_DBC.read_bytes()
        assert log.metadata["log_split"] == "1s" and log.metadata["bus"] == "virtual:long-split"
    assert [len(log.cycles) for log in logs] == [100, 100, 100, 0]
    assert logs[-1].summary["timing"]["cycles"] == 300
    # 3 s of Sec. 5.2: none of its windows ends by then, so nothing was judged, so no pass
    assert logs[-1].summary["criteria_counts"]["judged"] == 0 and logs[-1].summary["passed"] is False


@pytest.mark.timing
@pytest.mark.parametrize("named", ["base", "files", "dir", "glob"])
def test_replay_of_the_set_is_bit_identical_across_files(split_run, capsys, named):
    d = split_run.parent
    args = {
        "base": [str(split_run)],
        "files": [str(p) for p in sorted(d.glob("base-*.mcap"))],
        "dir": [str(d)],
        "glob": [str(d / "base-*.mcap")],
    }[named]
    assert main(["replay", *args]) == 0
    assert capsys.readouterr().out.strip() == (
        "302/302 commands byte-identical, modes identical (300 cycles, 601 frames in, 603 frames out) in 4 files"
    )


@pytest.mark.timing
def test_replay_of_a_set_with_a_missing_segment_says_so_and_exits_1(split_run, capsys):
    d = split_run.parent
    assert main(["replay", str(d / "base-0001.mcap"), str(d / "base-0003.mcap")]) == 1
    out = capsys.readouterr().out.splitlines()
    run_id = read_log(d / "base-0001.mcap").metadata["run_id"]
    assert out == [
        "101/101 commands byte-identical, modes identical (100 cycles, 201 frames in, 201 frames out) in 2 files",
        f"incomplete set: segment 2 of run {run_id} is missing",
        f"incomplete set: gap: cycles 100..199 are missing between {d / 'base-0001.mcap'} and "
        f"{d / 'base-0003.mcap'} (the earlier file is unfinished?)",
    ]


@pytest.mark.timing
def test_replay_of_a_set_that_stops_early_says_later_files_are_missing(split_run, capsys):
    d = split_run.parent
    assert main(["replay", str(d / "base-0001.mcap"), str(d / "base-0002.mcap")]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "201/201 commands byte-identical, modes identical (200 cycles, 401 frames in, 401 frames out) in 2 files",
        "incomplete set: the set ends with segment 2, not the run's last: later files are missing",
    ]


def test_replay_refuses_logs_of_two_runs(split_run, tmp_path, capsys):
    other = tmp_path / "other.mcap"
    assert main(["run", str(SEC52), "--bus", "virtual:long-other", "--lockstep", "--duration", "0.2",
                 "--log", str(other), "--allow-skip"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["replay", str(split_run), str(other)]) == 2
    assert "hil replay takes one run; the logs given are 2 runs" in capsys.readouterr().err


def test_report_takes_the_set_as_one_run(split_run, tmp_path, capsys):
    assert main(["report", str(split_run.parent), "-o", str(tmp_path / "rep")]) == 0
    [m] = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["label"] == "base" and m["timing"]["cycles"] == 300
    whole = []
    for p in sorted(split_run.parent.glob("base-*.mcap")):
        whole += read_log(p).cycles
    # 3 s of Sec. 5.2: only its first fault phase, [0, 10), reached, cut at the run's end
    assert [(r["start"], r["end"]) for r in m["phases"]] == [(0.0, 3.0)]
    expected = phase_table(WholeRun.of_records(whole), [(0.0, 10.0)])
    np.testing.assert_array_equal([r["max_abs_y"] for r in m["phases"]], [e.max_abs_y for e in expected])
