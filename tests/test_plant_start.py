"""`hil run` waits for the plant child to say it is ready; the start timeout counts from then."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from hil.errors import UserError
from hil.links.can.bus import parse_bus_spec
from hil.nodes.runner import PlantProcess, run_hil
from tests.netns_guard import require_private_netns
from tests.procs import plant_children


def _slow_start(monkeypatch: pytest.MonkeyPatch, shell: str) -> None:
    """Prefix the plant child's command with a shell snippet (runs before the interpreter)."""
    start = PlantProcess.start

    def delayed(self: PlantProcess) -> None:
        if self._thread is None:
            self._cmd = ["sh", "-c", f'{shell}; exec "$@"', "sh", *self._cmd]
        start(self)

    monkeypatch.setattr(PlantProcess, "start", delayed)


@pytest.mark.timing
def test_plant_slower_to_start_than_the_start_timeout_still_runs(sec52, monkeypatch):
    require_private_netns()
    # The plant takes 3 s to start; the controller waits only 1 s for the first state, which
    # counts from the plant's "ready": the run goes through.
    _slow_start(monkeypatch, "sleep 3")
    quick = replace(sec52, hil=replace(sec52.hil, start_timeout=1.0))
    outcome, code = run_hil(quick, parse_bus_spec("udp"), lockstep=True, duration=1.0)
    assert code == 0
    assert outcome.stats.cycles == 100 and outcome.stats.stepped == 100
    assert outcome.stats.safe_cycles == 0


def test_plant_that_dies_before_it_is_ready_is_one_clear_error(sec52, monkeypatch):
    require_private_netns()
    _slow_start(monkeypatch, "exit 7")
    with pytest.raises(UserError, match="plant emulator exited with code 7 before it was ready"):
        run_hil(sec52, parse_bus_spec("udp"), lockstep=True, duration=1.0)


def test_plant_that_never_gets_ready_times_out_with_the_setting_named(sec52, monkeypatch):
    require_private_netns()
    _slow_start(monkeypatch, "sleep 30")
    impatient = replace(sec52, hil=replace(sec52.hil, ready_timeout=1.5))
    with pytest.raises(UserError, match=r"did not get ready within 1.5 s \(\[hil\] ready_timeout\)"):
        run_hil(impatient, parse_bus_spec("udp"), lockstep=True, duration=1.0)


def test_hil_runs_plant_child_is_a_fork_named_hil_plant_leading_its_own_session_with_stdin_from_dev_null():
    # A fork saves the child an interpreter start and the imports done so far (a 5-cycle run
    # 0.257 against 0.420 s here); it must still look like the spawned `hil plant` it stands for.
    require_private_netns()
    run = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "paper_sec5_2", "--bus", "udp", "--lockstep", "--no-log"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        kids: list[int] = []
        while not kids and run.poll() is None:
            kids = plant_children(run.pid)
            time.sleep(0.005)
        assert len(kids) == 1, kids
        kid = kids[0]
        comm = Path(f"/proc/{kid}/comm").read_text().strip()
        cmdline = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
        session, parents, stdin = os.getsid(kid), os.getsid(run.pid), os.readlink(f"/proc/{kid}/fd/0")
    finally:
        out, err = run.communicate(timeout=120)
    assert run.returncode == 0, out + err
    assert comm == "hil plant" and b"run" in cmdline and b"plant" not in cmdline  # a fork, renamed
    assert session == kid != parents  # a terminal's Ctrl-C reaches only the parent
    assert stdin == "/dev/null"
    assert "plant: 3000 steps, 3000 commands, 0 safe steps" in err  # its output on the parent's stderr
