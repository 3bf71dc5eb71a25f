"""Whole runs on a hostile or loaded machine: a babbling third node floods the state and
command ids during a real-time run; both processes are paused mid-run in lockstep with
both cores busy. Over udp multicast in the private namespace (tests/netns.sh)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.log.reader import read_log
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns
from tests.procs import plant_children
from tests.witness import Witness, own_lateness

pytestmark = pytest.mark.timing  # every test here runs on the wall clock (pyproject.toml: markers)

SEC52 = CONFIGS / "paper_sec5_2.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))

FLOOD_CRITERIA = """
[[criteria]]
metric = "max_abs_y"
start = 8.0
end = 10.0
max = 0.05

[[criteria]]
metric = "max_abs_x2"
start = 0.0
end = 10.0
max = 3.2
"""


def _scenario_with(tmp_path: Path, criteria: str) -> Path:
    text = SEC52.read_text()
    path = tmp_path / "flooded.toml"
    path.write_text(text[: text.index("[[criteria]]")] + criteria)
    return path


def _hil(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *args],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_flood_of_random_frames_on_state_and_command_ids_reaches_neither_node(tmp_path):
    """A third process sends random frames on 0x120 and 0x121, 2 kHz on each, for the whole
    of a 10 s real-time run: the criteria pass, the flood is reported as babbling on both
    sides, and no random value was used (the states the controller used stay on the plant's
    trajectory: bounded and smooth)."""
    require_private_netns()
    scenario = _scenario_with(tmp_path, FLOOD_CRITERIA)
    log = tmp_path / "flood.mcap"
    flood = subprocess.Popen(
        [sys.executable, "-m", "tests.flood", "--bus", "udp", "--ids", "0x120,0x121", "--rate", "2000",
         "--duration", "13", "--seed", "7"],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(1.0)  # the flood is on before the nodes start
        with Witness(0.01) as w:  # beside the run, in the flood's load
            run = _hil("run", str(scenario), "--bus", "udp", "--duration", "10", "--log", str(log))
            out, err = run.communicate(timeout=120)
    finally:
        flood_out = flood.communicate(timeout=60)[0]  # it stops by itself after 13 s
    pauses = w.pauses
    assert pauses is not None
    assert run.returncode == 0, out + err
    assert out.count("PASS") == 2 and "FAIL" not in out
    assert "\n2 criteria: 2 judged, 2 passed, 0 failed, 0 not judged\n" in out  # both windows lie in the 10 s
    # The flood holds neither loop back: their late wake-ups and overruns are the machine's (the
    # witness's, in the same load), however many frames they read and refused. What the flood
    # costs the run in states (lost or refused on a flooded bus: the bus's doing, not a pause of
    # the machine, so nothing the witness could excuse) is printed; the criteria pass and no
    # random value is used (below).
    m = re.search(r"cycles: (\d+) run, (\d+) with a fresh state, \d+ overrun \(skipped\), (\d+) in SAFE, "
                  r"\d+ commands re-sent, (\d+) states skipped", out)  # fmt: skip
    assert m is not None, out
    fresh = int(m[2])
    own = own_lateness(out, err)
    print(f"\nflood: {m[0]}; {own}; {pauses}")
    assert pauses.own_excess(own) == {}, f"{own}; {pauses}"
    sent = int(re.search(r"sent (\d+) frames", flood_out).group(1))  # type: ignore[union-attr]
    assert sent > 20_000  # ~2 kHz on each id while it ran
    # The plant saw the flood on the command id, refused it and said so.
    plant = re.search(r"(\d+) frames rejected, (\d+) babbling onsets", err)
    assert plant is not None, err
    assert int(plant.group(1)) > 10_000 and int(plant.group(2)) >= 1
    contents = read_log(log)
    babbling = [e for e in contents.events if e["kind"] == "babbling"]
    assert babbling and "0x120 (plant_state)" in babbling[0]["message"]
    rx = [f for f in contents.frames if f["direction"] == "rx" and f["id"] == 0x120]
    refused = sum(1 for f in rx if f.get("reject") is not None)
    assert refused > 10_000
    used = [c for c in contents.cycles if c["stepped"]]
    assert len(used) == fresh  # the log's records are the summary's
    x1 = np.array([c["x1"] for c in used])
    x2 = np.array([c["x2"] for c in used])
    # Pairs of consecutive cycles whose states the firmware took as one sample apart (no lost
    # state between them, no restart): where a random value used would show as a jump.
    one = (
        (np.diff([c["cycle"] for c in used]) == 1)
        & (np.array([c.get("periods", 1) for c in used[1:]]) == 1)
        & ~np.array([c["restart"] for c in used[1:]])
    )
    dx1 = np.abs(np.diff(x1))
    # The genuine trajectory: |x1| <= 1, |x2| <= 3.19, and x1 moves < 0.03 per sample (x1' = x2,
    # so at most 0.032 per Ts; the simulation's largest step is 0.0223, in the first 0.2 s;
    # measured 0.0213-0.0222 here). A random frame's x1 used once would jump by up to the
    # signal's range (+-83.9). Across a lost state or a restart x1 moves more (measured up to
    # 0.046 over 3 samples, and 0.040 over a restart after SAFE cycles of a loaded machine).
    assert np.max(np.abs(x1)) <= 1.0 and np.max(np.abs(x2)) <= 3.2
    assert one.sum() >= 800  # the samples the check below needs (a count of the run's, not a time)
    assert np.max(dx1[one]) < 0.03
    assert np.max(dx1) <= 0.1
    summary = contents.summary
    assert summary is not None and summary["passed"] is True
    assert summary["criteria_counts"] == {"total": 2, "judged": 2, "passed": 2, "failed": 0, "not_judged": 0}


def _plant_child(parent: int, timeout: float = 60.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = plant_children(parent)
        if kids:
            return kids[0]
        time.sleep(0.02)
    raise AssertionError("plant child never started")


def _pause(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    os.kill(pid, signal.SIGCONT)


def test_lockstep_is_bit_identical_to_the_sim_with_both_processes_paused_and_both_cores_busy(tmp_path):
    require_private_netns()
    log = tmp_path / "paused.mcap"
    burners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)
    ]
    try:
        run = _hil("run", str(SEC52), "--bus", "udp", "--lockstep", "--log", str(log))
        plant = _plant_child(run.pid)
        time.sleep(0.5)
        _pause(run.pid, 0.3)  # the controller (a debugger, a swap-in, a busy CI runner)
        time.sleep(0.2)
        _pause(plant, 0.3)  # and the plant
        still_running = run.poll() is None
        out, err = run.communicate(timeout=300)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert still_running, "the run ended before both pauses: make it longer"
    assert run.returncode == 0, out + err
    assert "0 in SAFE" in out
    contents = read_log(log)
    summary = contents.summary
    assert summary is not None and summary["timing"]["safe_cycles"] == 0
    u = np.array([c["u"] for c in contents.cycles])
    x1 = np.array([c["x1"] for c in contents.cycles])
    sim = simulate(load_scenario(SEC52), codec=True)
    assert len(u) == len(sim) == 3000
    assert u.tobytes() == sim["u"].tobytes()
    assert x1.tobytes() == sim["x1"].tobytes()
