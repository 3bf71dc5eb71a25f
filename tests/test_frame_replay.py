"""``hil replay --frames``: the real controller node fed a log's received frames sends the
log's sent frames, byte for byte, with the same modes; a changed frame or setting shows at
the cycle it must. Runs over udp or MAVLink are inside the private namespace (tests/netns.sh)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

import hil.links.open as link_open
from hil.cli import main
from hil.diagnose.framereplay import FrameReplayResult, frame_replay
from hil.log.reader import LogContents, read_log
from hil.log.recorder import Recorder
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns
from tests.procs import plant_children
from tests.witness import OwnLateness, Pauses, Witness

SEC52 = CONFIGS / "paper_sec5_2.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
MAV_PORT = 14591  # tests/test_mavlink.py uses 14571-14578, tests/test_mavlink_log.py 14581


def _replay(contents: LogContents, *overrides: str) -> FrameReplayResult:
    return frame_replay(
        contents.cycles,
        contents.frames,
        contents.mavlink,
        contents.attachments,
        contents.metadata,
        Path(contents.path),
        overrides,
        complete=contents.complete,
        summary=contents.summary,
    )


def _tx_commands(records: list[dict]) -> int:
    return sum(1 for f in records if f["direction"] == "tx" and f.get("kind") == "actuator_command")


def _expected_line(contents: LogContents, records: list[dict]) -> str:
    n = _tx_commands(records)
    rx = sum(1 for f in records if f["direction"] == "rx")
    tx = sum(1 for f in records if f["direction"] == "tx")
    return (
        f"{n}/{n} commands byte-identical, modes identical "
        f"({len(contents.cycles)} cycles, {rx} frames in, {tx} frames out)"
    )


def _run_hil(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", "run", str(SEC52), *args],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


# ---------------------------------------------------------------------------------- logs


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fr") / "lockstep.mcap"
    argv = ["run", str(SEC52), "--bus", "virtual:frame-replay", "--lockstep", "--duration", "5",
            "--allow-skip", "--log", str(path)]  # fmt: skip
    assert main(argv) == 0
    return path


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory) -> tuple[Path, Pauses]:
    """A 3 s real-time run's log, and what the witness beside it saw."""
    require_private_netns()
    path = tmp_path_factory.mktemp("fr") / "realtime.mcap"
    argv = ["run", str(SEC52), "--bus", "udp", "--duration", "3", "--allow-skip", "--log", str(path)]
    with Witness(0.01) as w:
        assert main(argv) == 0
    assert w.pauses is not None
    return path, w.pauses


@pytest.fixture(scope="module")
def realtime_log(realtime_run) -> Path:
    return realtime_run[0]


# ------------------------------------------------------------------------- (a) lockstep


def test_lockstep_log_replays_from_its_frames_byte_identical(lockstep_log, capsys):
    contents = read_log(lockstep_log)
    assert len(contents.cycles) == 500
    resent = contents.summary["timing"]["resent_commands"]
    assert _tx_commands(contents.frames) == 502 + resent  # cycle 0's goes twice, and the shutdown's
    assert main(["replay", str(lockstep_log), "--frames"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == _expected_line(contents, contents.frames)
    assert out.startswith(
        f"{502 + resent}/{502 + resent} commands byte-identical, modes identical (500 cycles"
    )


def test_replay_without_frames_still_proves_the_firmware_model(lockstep_log, capsys):
    assert main(["replay", str(lockstep_log), "--fast"]) == 0
    assert capsys.readouterr().out.strip() == "500/500 cycles bit-identical"


def test_replay_replays_from_the_frames_by_default_and_frames_is_an_alias(lockstep_log, capsys):
    assert main(["replay", str(lockstep_log), "--frames"]) == 0
    with_flag = capsys.readouterr().out.strip()
    assert main(["replay", str(lockstep_log)]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == with_flag and " commands byte-identical, modes identical (500 cycles" in with_flag
    assert captured.err == ""
    for both in (["--fast", "--frames"], ["--fast", "--closed-loop"]):
        assert main(["replay", str(lockstep_log), *both]) == 2
        assert "choose one" in capsys.readouterr().err


def test_a_log_without_frames_replays_its_cycle_records_with_a_notice(tmp_path, capsys):
    sim_log = tmp_path / "sim.mcap"
    assert main(["sim", str(SEC52), "--log", str(sim_log)]) == 0
    capsys.readouterr()
    assert main(["replay", str(sim_log)]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == "3000/3000 cycles bit-identical"
    [notice] = captured.err.strip().splitlines()
    assert notice.startswith("hil: notice: ") and "no frames" in notice and "cycle records instead (as --fast)" in notice
    assert main(["replay", str(sim_log), "--frames"]) == 2  # asked for the frames: no fallback
    assert "no frames" in capsys.readouterr().err


# ----------------------------------------------------------------------- (b) real time


@pytest.mark.timing
def test_realtime_udp_log_replays_from_its_frames_byte_identical(realtime_run, capsys):
    realtime_log, pauses = realtime_run
    contents = read_log(realtime_log)
    timing = contents.summary["timing"]
    # 3 s of Ts = 10 ms: each cycle run (and logged) or skipped by an overrun; what the run lost,
    # the loop's overruns and its late wake-ups no more than the machine's pauses (the witness's).
    assert len(contents.cycles) == timing["cycles"] and timing["cycles"] + timing["overruns"] == 300, timing
    late = OwnLateness(controller=sum(c["lateness"] > 0.005 for c in contents.cycles))
    assert pauses.timing_excess(timing) | pauses.own_excess(late) == {}, f"{timing}; {late}; {pauses}"
    ages = [c["state_age"] for c in contents.cycles if c["state_age"] is not None]
    assert max(ages) > 0.001  # the watchdog input of (f) below is real, not logical
    assert main(["replay", str(realtime_log), "--frames"]) == 0
    assert capsys.readouterr().out.strip() == _expected_line(contents, contents.frames)


# ------------------------------------------------------------- (f) a changed watchdog


@pytest.mark.timing
def test_a_one_ms_watchdog_shows_at_the_first_cycle_whose_state_is_older(realtime_log, capsys):
    contents = read_log(realtime_log)
    cycles = contents.cycles
    first_run = next(i for i, c in enumerate(cycles) if c["mode"] == "RUN")
    expected = next(c["cycle"] for c in cycles[first_run + 1 :] if c["state_age"] > 0.001)
    result = _replay(contents, "hil.max_state_age=0.001")
    d = result.difference
    assert d is not None and d.cycle == expected
    assert (d.mode_recorded, d.mode_replayed) == ("RUN", "SAFE") and d.kind == "actuator_command"
    assert d.command_recorded != d.command_replayed != "-"
    assert main(["replay", str(realtime_log), "--frames", "--set", "hil.max_state_age=0.001"]) == 1
    out = capsys.readouterr().out
    assert f"first difference at cycle {expected}: actuator_command frame recorded" in out
    assert "mode recorded RUN, replayed SAFE" in out and "frames in: 0x" in out


# ----------------------------------------------------------------------- (c) SAFE cycles


@pytest.mark.timing
def test_log_with_safe_cycles_from_a_paused_plant_replays_byte_identical(tmp_path, capsys):
    require_private_netns()
    log = tmp_path / "paused.mcap"
    run = _run_hil("--bus", "udp", "--duration", "6", "--allow-skip", "--log", str(log))
    end = time.monotonic() + 60
    while not (kids := plant_children(run.pid)) and time.monotonic() < end:
        time.sleep(0.02)
    assert kids, "plant child never started"
    time.sleep(3.0)  # well into the run, whatever the plant's start-up took
    os.kill(kids[0], signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(kids[0], signal.SIGCONT)
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, out + err
    contents = read_log(log)
    safe = [c["cycle"] for c in contents.cycles if c["mode"] == "SAFE"]
    assert len(safe) >= 5  # no states for a while (the plant catches up after SIGCONT), then recovery
    assert contents.summary["timing"]["safe_cycles"] == len(safe)
    result = _replay(contents)
    assert result.ok, result.describe()
    assert result.cycles == len(contents.cycles) and result.identical == result.commands
    assert main(["replay", str(log), "--frames"]) == 0
    assert capsys.readouterr().out.strip() == _expected_line(contents, contents.frames)


# ----------------------------------------------------------------------- (d) lost frames


class _DropEvery:
    """A python-can bus that loses every ``n``-th frame of one id on receive."""

    def __init__(self, bus: can.BusABC, can_id: int, n: int) -> None:
        self._bus, self._id, self._n, self._seen = bus, can_id, n, 0
        self.dropped = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        if msg is not None and msg.arbitration_id == self._id and not msg.is_error_frame:
            self._seen += 1
            if self._seen % self._n == 0:
                self.dropped += 1
                return None  # lost on the way; the port waits for the next
        return msg

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


@pytest.mark.timing
def test_realtime_log_with_every_50th_state_lost_replays_byte_identical(tmp_path, monkeypatch, capsys):
    from hil.links.can.codec import Encoder

    state_id = Encoder().ids.plant_state
    buses: list[_DropEvery] = []
    real_open = link_open.open_bus

    def lossy(spec):
        bus = _DropEvery(real_open(spec), state_id, 50)
        buses.append(bus)
        return bus

    monkeypatch.setattr(link_open, "open_bus", lossy)
    log = tmp_path / "lossy.mcap"
    argv = ["run", str(SEC52), "--bus", "virtual:frame-replay-lossy", "--duration", "3", "--allow-skip",
            "--log", str(log)]  # fmt: skip
    assert main(argv) == 0
    monkeypatch.undo()
    capsys.readouterr()
    dropped = sum(b.dropped for b in buses)
    assert dropped >= 5
    contents = read_log(log)
    assert contents.summary["frames"]["lost"] >= dropped - 1  # each loss shows in the counters
    periods = [c["periods"] for c in contents.cycles if c["stepped"]]
    assert max(periods) >= 2  # the firmware differenced over the gap
    result = _replay(contents)
    assert result.ok, result.describe()
    assert main(["replay", str(log), "--frames"]) == 0
    assert capsys.readouterr().out.strip() == _expected_line(contents, contents.frames)


# ------------------------------------------------------------------ (e) one bit changed


def test_one_bit_changed_in_one_received_state_shows_at_its_cycle(lockstep_log):
    contents = read_log(lockstep_log)
    target = 100
    cycles = contents.cycles
    before, now = cycles[target - 1]["now"], cycles[target]["now"]
    frames = [dict(f) for f in contents.frames]
    [i] = [
        i
        for i, f in enumerate(frames)
        if f["direction"] == "rx" and f.get("kind") == "plant_state" and f.get("reject") is None
        and before < f["mono"] <= now
    ]  # fmt: skip
    data = bytearray.fromhex(frames[i]["data"])
    data[2] ^= 0x01  # one bit of x1
    frames[i]["data"] = data.hex()
    contents.frames = frames
    result = _replay(contents)
    d = result.difference
    assert d is not None and d.cycle == target, result.describe()
    assert d.kind == "actuator_command" and d.command_recorded != d.command_replayed
    assert any("plant_state" in f and data.hex() in f for f in d.frames_in)
    assert (d.mode_recorded, d.mode_replayed) == ("RUN", "RUN")  # a lost state in lockstep: no SAFE
    # every command before the changed frame's cycle was identical: cycle 0 sends two
    assert result.identical == target + 1 and result.cycles == target + 1


# --------------------------------------------------------------------------- (g) MAVLink


def test_mavlink_lockstep_log_replays_byte_identical(tmp_path, capsys):
    require_private_netns()
    log = tmp_path / "mav.mcap"
    argv = ["run", str(SEC52), "--bus", f"mavlink:udpin:127.0.0.1:{MAV_PORT}", "--lockstep", "--duration", "3",
            "--no-gcs", "--allow-skip", "--log", str(log)]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    contents = read_log(log)
    assert contents.frames == [] and len(contents.cycles) == 300
    result = _replay(contents)
    assert result.ok and result.transport == "mavlink", result.describe()
    # the first heartbeat went nowhere (no peer heard yet) but used sequence number 0
    assert result.unsent == 1
    assert result.identical == result.commands == _tx_commands(contents.mavlink) >= 301
    assert main(["replay", str(log), "--frames"]) == 0
    assert capsys.readouterr().out.strip() == _expected_line(contents, contents.mavlink)


# ---------------------------------------------------------------------------- old logs


def test_a_log_from_before_frame_replay_is_one_line_exit_2_and_replays_by_cycles(
    lockstep_log, tmp_path, capsys
):
    contents = read_log(lockstep_log)
    old = tmp_path / "old.mcap"
    with Recorder(old, attachments=contents.attachments, metadata=contents.metadata) as rec:
        for f in contents.frames:
            rec.frame({k: v for k, v in f.items() if k not in ("mono", "arrival", "extended")})
        for c in contents.cycles:
            rec.cycle({k: v for k, v in c.items() if k != "now"})
    assert main(["replay", str(old), "--frames"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no 'now'" in err and "replay without --frames" in err
    assert main(["replay", str(old)]) == 0
    assert capsys.readouterr().out.strip() == "500/500 cycles bit-identical"


# ------------------------------------------------------------------ a user DBC layout


@pytest.mark.timing
def test_a_user_dbc_run_replays_with_the_dbc_attached_to_its_log(tmp_path, capsys):
    data = ROOT / "tests" / "data"
    config = tmp_path / "actuator_e2e.toml"  # with its DBC here, and nowhere once the run is done
    config.write_bytes((data / "actuator_e2e.toml").read_bytes())
    (tmp_path / "actuator_e2e.dbc").write_bytes((data / "actuator_e2e.dbc").read_bytes())
    log = tmp_path / "user.mcap"
    argv = ["run", str(config), "--bus", "virtual:frame-replay-user", "--lockstep", "--duration", "3",
            "--allow-skip", "--log", str(log)]  # fmt: skip
    assert main(argv) == 0
    (tmp_path / "actuator_e2e.dbc").unlink()
    capsys.readouterr()
    contents = read_log(log)
    assert main(["replay", str(log), "--frames"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == _expected_line(contents, contents.frames)
    assert out.startswith("302/302 commands byte-identical, modes identical (300 cycles")
