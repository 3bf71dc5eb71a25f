"""The two ways a log is written for a loop with no deadline: inline (``Recorder(inline=True)``,
in the loop's own thread when it waits) and in a process of its own (``OffloadedRecorder``). Both
write what the writer thread writes, lose nothing, and say their errors naming the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.log.offload import BATCH, OffloadedRecorder
from hil.log.reader import read_log
from hil.log.recorder import INLINE_BATCH, LogError, Recorder

ROOT = Path(__file__).resolve().parent.parent


def frame(i: int) -> dict:
    return {"timestamp": 1.7e9 + i * 1e-3, "id": 0x120, "dlc": 8, "data": f"{i:016x}", "direction": "rx",
            "kind": "plant_state", "extended": False, "mono": 100.0 + i * 1e-3, "t": i * 0.01}  # fmt: skip


def step(i: int) -> dict:
    return {"step": i, "t": i * 0.01, "x1": 0.1 * i, "x2": -0.2 * i, "u": 0.5, "safe": False, "late": False}


def sigint_ignored(pid: int) -> bool:
    """The kernel's word: SIGINT (2) in the process's ignored set."""
    status = Path(f"/proc/{pid}/status").read_text()
    mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:")), 16)
    return bool(mask & (1 << (signal.SIGINT - 1)))


def ended(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] in "ZX"
    except FileNotFoundError:
        return True


def feed(rec, n: int) -> None:
    for i in range(n):
        rec.frame(frame(i))
        rec.plant_step(step(i))


def messages(path: Path) -> dict[str, list[dict]]:
    log = read_log(path)
    assert log.complete, log.warning
    drop = ("wall_time",)  # the wall clock at the record: the only field that differs between two writes
    return {
        "frames": [{k: v for k, v in r.items() if k not in drop} for r in log.frames],
        "steps": [{k: v for k, v in r.items() if k not in drop} for r in log.plant_steps],
    }


def test_an_inline_recorder_starts_no_thread_and_writes_when_the_loop_waits(tmp_path):
    before = threading.active_count()
    rec = Recorder(tmp_path / "inline.mcap", time_base="run", inline=True)
    assert threading.active_count() == before
    feed(rec, 5)  # 10 records, fewer than a batch: held until the loop says it waits
    assert sum(rec.counts.values()) == 0
    rec.loop_busy(True)
    assert sum(rec.counts.values()) == 0
    rec.loop_busy(False)
    assert rec.counts["/can/frames"] == 5 and rec.counts["/hil/plant_step"] == 5
    # a loop that never says it waits: written every INLINE_BATCH records all the same
    feed(rec, INLINE_BATCH // 2)
    assert rec.counts["/can/frames"] + rec.counts["/hil/plant_step"] == 10 + INLINE_BATCH
    rec.close({"run": "inline"})
    log = read_log(tmp_path / "inline.mcap")
    assert len(log.frames) == 5 + INLINE_BATCH // 2 and log.summary["run"] == "inline"
    assert log.summary["log_dropped"] == 0


def test_inline_offloaded_and_threaded_recorders_write_the_same_messages(tmp_path):
    n = 3000  # 6000 records: many batches and chunks
    paths = {}
    for how in ("thread", "inline", "offload"):
        paths[how] = tmp_path / f"{how}.mcap"
        if how == "offload":
            rec = OffloadedRecorder(paths[how], metadata={"m": "1"}, attachments={"a.txt": b"x"}, time_base="run")
        else:
            rec = Recorder(paths[how], metadata={"m": "1"}, attachments={"a.txt": b"x"}, time_base="run",
                           inline=how == "inline")  # fmt: skip
        feed(rec, n)
        rec.loop_busy(False)
        rec.close({"n": n})
        assert rec.counts["/can/frames"] == n and rec.counts["/hil/plant_step"] == n and rec.dropped == 0
    thread = messages(paths["thread"])
    assert len(thread["frames"]) == n and len(thread["steps"]) == n
    assert messages(paths["inline"]) == thread
    assert messages(paths["offload"]) == thread
    off = read_log(paths["offload"])
    assert off.metadata["m"] == "1" and off.attachments["a.txt"] == b"x" and off.summary["n"] == n


def test_the_offloaded_writer_takes_values_marshal_does_not_know_and_its_child_ends_at_close(tmp_path):
    rec = OffloadedRecorder(tmp_path / "np.mcap", time_base="run")
    rec.plant_step({"step": 0, "t": 0.0, "x1": np.float64(0.25), "x2": np.float32(-0.5), "u": 1.0})
    feed(rec, BATCH)  # a full batch goes at once, the loop never saying it waits
    rec.close()
    assert rec._proc.poll() is not None  # no writer process outlives the log
    steps = read_log(tmp_path / "np.mcap").plant_steps
    assert len(steps) == BATCH + 1 and steps[0]["x1"] == 0.25 and steps[0]["x2"] == -0.5


def test_an_offloaded_log_that_cannot_be_created_is_refused_at_once_naming_the_file(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(LogError, match=f"cannot create log {blocker}/run.mcap"):
        OffloadedRecorder(blocker / "run.mcap")


def test_a_disk_full_in_the_writer_process_is_a_log_error_naming_the_file_at_close():
    rec = OffloadedRecorder("/dev/full", time_base="run")  # Linux's device whose every write is ENOSPC
    feed(rec, 10)
    with pytest.raises(LogError, match="/dev/full"):
        rec.close()


def test_the_writer_process_ignores_sigint_and_a_split_log_comes_back_as_its_files(tmp_path):
    rec = OffloadedRecorder(tmp_path / "split", time_base="run", split_cycles=100, ts=0.01)
    assert os.getpgid(rec._proc.pid) != os.getpgid(0)  # a terminal's Ctrl-C does not reach it
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not sigint_ignored(rec._proc.pid):
        time.sleep(0.01)
    os.kill(rec._proc.pid, signal.SIGINT)  # sent to it all the same
    for i in range(250):
        rec.cycle({"cycle": i, "t": i * 0.01, "u": 0.0})
    time.sleep(0.2)
    assert rec._proc.poll() is None
    rec.close({})
    assert [p.name for p in rec.paths] == ["split-0001.mcap", "split-0002.mcap", "split-0003.mcap"]
    assert [len(read_log(p).cycles) for p in rec.paths] == [100, 100, 50]


def test_a_run_killed_outright_still_leaves_a_finished_offloaded_log_saying_so(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal, sys
        from hil.log.offload import OffloadedRecorder
        rec = OffloadedRecorder({str(path)!r}, time_base="run")
        for i in range(1000):
            rec.plant_step({{"step": i, "t": i * 0.01, "x1": 0.0, "x2": 0.0, "u": 0.0}})
        rec.drain()
        print(rec._proc.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    assert run.returncode == -signal.SIGKILL, run.stderr
    child = int(run.stdout.split()[0])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not ended(child):
        time.sleep(0.05)
    assert ended(child)  # the writer ended with its pipe
    log = read_log(path)
    assert log.complete and len(log.plant_steps) == 1000
    assert log.summary["log_closed_at_exit"] is True
    assert "without closing" in json.dumps(log.summary)
