"""Logs of HIL runs: replay bit for bit, report figures and metrics, survive SIGKILL."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.diagnose.replay import replay, scenario_from_log
from hil.links.can.codec import DEFAULT_DBC
from hil.log.reader import LogError, read_log
from hil.scenario.criteria import metric
from hil.trace import Trace
from tests.conftest import CONFIGS
from tests.witness import Witness

SEC52 = CONFIGS / "paper_sec5_2.toml"


@pytest.fixture(scope="module")
def hil_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "run.mcap"
    assert main(["run", str(SEC52), "--bus", "virtual:replay-test", "--lockstep", "--log", str(path)]) == 0
    return path


def test_lockstep_hil_log_replays_all_3000_cycles_bit_identical(hil_log, capsys):
    assert main(["replay", str(hil_log), "--fast"]) == 0
    assert capsys.readouterr().out.strip() == "3000/3000 cycles bit-identical"


def test_replay_with_a_changed_parameter_diverges_and_names_the_cycle(hil_log, capsys):
    assert main(["replay", str(hil_log), "--fast", "--set", "controller.anneftcs.k=14.0"]) == 1
    out = capsys.readouterr().out
    assert "first divergence at cycle 2: u2 recorded" in out and "inputs: x1=" in out
    contents = read_log(hil_log)
    sc = scenario_from_log(contents.attachments, hil_log, ["controller.anneftcs.seed=2"])
    result = replay(sc, contents.cycles)
    assert not result.ok and result.divergence.cycle == 0 and result.identical == 0


def test_log_holds_every_cycle_and_frame_and_the_files_used(hil_log):
    contents = read_log(hil_log)
    assert contents.complete and contents.warning is None
    assert [c["cycle"] for c in contents.cycles] == list(range(3000))
    rx = [f for f in contents.frames if f["direction"] == "rx"]
    tx = [f for f in contents.frames if f["direction"] == "tx"]
    resent = contents.summary["timing"]["resent_commands"]  # lockstep recovery under load, usually 0
    assert sum(1 for f in rx if f.get("reject") is None) == 6000  # absent: accepted
    assert sum(1 for f in rx if f.get("reject") == "stale") == resent
    assert len(tx) == 6003 + resent  # the first command goes out twice (E2E synchronisation)
    assert len(contents.fault_truth) == 3000
    assert contents.attachments["config.toml"] == SEC52.read_bytes()
    assert contents.attachments["hil.dbc"] == DEFAULT_DBC.read_bytes()
    meta = contents.metadata
    assert meta["seed"] == "1" and meta["bus"] == "virtual:replay-test" and meta["hil_version"]
    assert contents.summary["passed"] is True and contents.summary["frames"]["accepted"] == 6000
    # the whole 30 s run: every criterion judged, none passed for being skipped
    assert contents.summary["criteria_counts"] == {"total": 6, "judged": 6, "passed": 6, "failed": 0, "not_judged": 0}
    assert [c["judged"] for c in contents.summary["criteria"]] == [True] * 6
    assert any(e["kind"] == "mode" and "INIT -> RUN" in e["message"] for e in contents.events)


def test_report_metrics_equal_those_computed_from_the_cycle_records(hil_log, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(hil_log), "-o", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())[0]
    cycles = read_log(hil_log).cycles
    tr = Trace.from_cycle_records(cycles, "direct")
    for row, (a, b) in zip(data["phases"], [(0, 10), (10, 20), (20, 30)], strict=True):
        assert (row["start"], row["end"]) == (a, b)
        assert row["max_abs_y"] == max(abs(c["x1"]) for c in cycles if a <= c["t"] < b)
        assert row["rms_y"] == pytest.approx(metric(tr, "rms_y", a, b), rel=1e-12)
        assert row["total_variation_u"] == pytest.approx(metric(tr, "total_variation_u", a, b), rel=1e-12)
    summary = read_log(hil_log).summary
    assert data["frames"]["accepted"] == 6000 == summary["frames"]["accepted"]
    assert data["frames"]["sent"] == summary["frames"]["sent"]
    assert data["timing"]["cycles"] == 3000
    md = (out / "metrics.md").read_text()
    assert "| 20-30 |" in md and f"Frames: received {data['frames']['received']}, sent" in md
    assert "accepted 6000" in md
    for name in ("fig3.png", "lateness.png", "modes.png"):
        png = (out / name).read_bytes()
        assert png[:4] == b"\x89PNG" and len(png) > 8_000


def test_report_overlays_several_logs(hil_log, tmp_path, capsys):
    sim_log = tmp_path / "sim.mcap"
    assert main(["sim", str(SEC52), "--log", str(sim_log)]) == 0
    assert main(["replay", str(sim_log)]) == 0
    out = tmp_path / "both"
    assert main(["report", str(hil_log), str(sim_log), "-o", str(out)]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert [d["label"] for d in data] == ["run", "sim"]
    assert data[0]["phases"][2]["max_abs_y"] == pytest.approx(data[1]["phases"][2]["max_abs_y"], abs=1e-2)


def _logged_cycles(path: Path) -> int:
    """The cycles of a log being written, as far as it reads now (none while it has no chunk)."""
    try:
        return len(read_log(path).cycles)
    except LogError:  # not there yet, or no whole chunk yet: the reader refuses it
        return 0


@pytest.mark.timing
def test_sigkilled_controller_leaves_a_log_with_all_cycles_older_than_one_second(tmp_path, capsys):
    log = tmp_path / "killed.mcap"
    with Witness(0.01) as w:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hil", "run", str(SEC52), "--bus", "virtual", "--log", str(log)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        while _logged_cycles(log) < 150:  # killed once the log has some: however long the start took
            time.sleep(0.2)
        killed_at = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
    assert w.pauses is not None
    contents = read_log(log)
    assert not contents.complete and "unfinished" in contents.warning
    cycles = contents.cycles
    numbers = [c["cycle"] for c in cycles]
    assert numbers[0] == 0 and numbers == sorted(set(numbers))
    # nothing is missing in between but the cycles that overruns skipped (a loaded machine)
    skipped = sum(
        int(e["message"].split("skipped ")[1].split()[0])
        for e in contents.events
        if e["kind"] == "overrun" and int(e["message"].split()[1]) <= numbers[-1]
    )
    assert numbers[-1] + 1 - len(numbers) == skipped
    assert len(cycles) >= 150  # what it had before the kill
    # At most the last second is lost (a chunk ends every 0.5 s), and what the machine's pauses
    # (the witness's) held the writer back.
    print(f"\nkilled: the last {killed_at - cycles[-1]['wake']:.2f} s lost; {w.pauses}")
    assert w.pauses.delay_excess("lost before the kill", killed_at - cycles[-1]["wake"], 1.0) == {}, str(w.pauses)
    assert contents.attachments["config.toml"] == SEC52.read_bytes()

    assert main(["replay", str(log), "--fast"]) == 0
    captured = capsys.readouterr()
    assert f"{len(cycles)}/{len(cycles)} cycles bit-identical (log unfinished" in captured.out
    assert "unfinished" in captured.err
    assert main(["report", str(log), "-o", str(tmp_path / "rep")]) == 0
    data = json.loads((tmp_path / "rep" / "metrics.json").read_text())[0]
    assert data["timing"]["cycles"] == len(cycles) and "(unfinished)" in data["label"]


def test_exported_candump_log_of_a_hil_run_reads_back_every_frame(hil_log, tmp_path, capsys):
    import can

    out = tmp_path / "frames.log"
    assert main(["export", str(hil_log), "--format", "log", "-o", str(out)]) == 0
    frames = read_log(hil_log).frames
    back = list(can.CanutilsLogReader(str(out)))
    assert len(back) == len(frames) >= 12002
    assert [m.arbitration_id for m in back[:50]] == [f["id"] for f in frames[:50]]
    assert bytes(back[-1].data).hex() == frames[-1]["data"]


@pytest.mark.parametrize("command", ["replay", "report", "export"])
@pytest.mark.parametrize("content", [b"", b"not an mcap file at all\n", b"\x89MCAP0\r\n"[:5], None])
def test_corrupt_or_missing_log_gives_one_line_error_and_exit_2(tmp_path, capsys, command, content):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    argv = {
        "replay": ["replay", str(path)],
        "report": ["report", str(path), "-o", str(tmp_path / "r")],
        "export": ["export", str(path), "--format", "csv"],
    }[command]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "Traceback" not in err[0]


def test_truncated_log_gives_partial_result_with_warning(hil_log, tmp_path, capsys):
    data = hil_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay", str(cut), "--fast"]) == 0  # the cycle records
    captured = capsys.readouterr()
    n = int(captured.out.split("/")[0])
    assert 500 < n < 3000 and "unfinished" in captured.err


def test_a_log_cut_anywhere_replays_from_its_frames_up_to_its_last_cycle_record(hil_log, tmp_path, capsys):
    # Frames are logged as sent, a cycle's record at the cycle's end: a cut can keep the
    # frames of a cycle whose record it lost. Those are left out of the comparison and said
    # (a cut in 11 places of the 30 s log: 5 of them had such frames in an earlier check).
    data = hil_log.read_bytes()
    with_lost = 0
    for i in range(1, 12):
        cut = tmp_path / f"cut{i}.mcap"
        cut.write_bytes(data[: len(data) * i // 12])
        assert main(["replay", str(cut)]) == 0, (i, capsys.readouterr())
        out = capsys.readouterr().out
        m = re.match(r"(\d+)/(\d+) commands byte-identical, modes identical \((\d+) cycles", out)
        assert m is not None and m.group(1) == m.group(2), out
        assert int(m.group(3)) >= 3000 * i // 12 - 100, out  # about the share of the cycles kept
        with_lost += "belong to a cycle the cut lost: not compared" in out
    assert with_lost >= 1


def test_log_without_config_attachment_cannot_be_replayed(tmp_path, capsys):
    from hil.log.recorder import Recorder

    path = tmp_path / "noconf.mcap"
    with Recorder(path) as rec:
        rec.cycle(
            {
                "cycle": 0,
                "t": 0.0,
                "mode": "RUN",
                "stepped": False,
                "adapt": False,
                "restart": False,
                "u": 0.0,
            }
        )
    assert main(["replay", str(path)]) == 2
    assert "no 'config.toml' attachment" in capsys.readouterr().err


def test_sim_log_without_codec_has_no_frames_and_with_codec_has_them(tmp_path):
    plain, coded = tmp_path / "p.mcap", tmp_path / "c.mcap"
    assert main(["sim", str(SEC52), "--log", str(plain)]) == 0
    assert main(["sim", str(SEC52), "--codec", "--log", str(coded)]) == 0
    assert read_log(plain).frames == []
    assert len(read_log(coded).frames) == 6000
    assert np.isfinite([c["u"] for c in read_log(coded).cycles]).all()
