"""`hil run` / `hil control` / `hil plant` from the command line: errors, signals, orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import main
from tests.conftest import CONFIGS
from tests.netns_guard import require_private_netns
from tests.procs import plant_children

SEC52 = str(CONFIGS / "paper_sec5_2.toml")


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["run", SEC52, "--bus", "socketcan:vcan7"], "no network interface 'vcan7'"),
        (["control", SEC52, "--bus", "socketcan:vcan7"], "modprobe vcan"),
        (["plant", SEC52, "--bus", "socketcan:vcan7"], "vcan7"),
        (["run", SEC52, "--bus", "carrier-pigeon"], "unknown python-can interface 'carrier-pigeon'"),
        (["run", SEC52, "--bus", "udp:10.0.0.1"], "not an IPv4 multicast group"),
        (["run", SEC52, "--bus", "socketcan"], "name the interface"),
        (["run", SEC52, "--duration", "-1"], "--duration must be > 0"),
        (["run", "/nonexistent/x.toml"], "cannot read file"),
    ],
)
def test_bad_bus_or_input_gives_one_line_error_and_exit_2(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("hil: error:")


def test_bad_config_for_run_gives_one_line_error_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(SEC52).read_text().replace("[hil]", "").replace("centres = 10", "centres = -1"))
    assert main(["run", str(bad), "--bus", "virtual"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "centres" in err[0] and str(bad) in err[0]


def test_udp_bus_is_refused_outside_a_private_namespace(monkeypatch, capsys):
    import hil.links.can.bus

    monkeypatch.setattr(hil.links.can.bus, "in_private_netns", lambda: False)
    assert main(["control", SEC52, "--bus", "udp", "--duration", "1", "--no-log"]) == 2
    assert "private network namespace" in capsys.readouterr().err


@pytest.mark.timing
def test_run_over_virtual_bus_exits_0_when_all_6_criteria_are_judged_and_pass(capsys):
    assert main(["run", SEC52, "--bus", "virtual:cli-test", "--lockstep", "--no-log"]) == 0
    out = capsys.readouterr().out
    assert out.count("PASS") == 6 and "(accepted 6000, lost 0, rejected " in out
    assert "6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged" in out.splitlines()
    # The plant's first state is used once its re-send confirms it (E2E synchronisation).
    assert "rejected 0; 1 held back while synchronising)" in out


def test_auto_bus_without_vcan0_says_why_and_how_to_create_it(capsys):
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("vcan0 exists here: auto picks it")
    assert main(["run", SEC52, "--lockstep", "--duration", "1", "--no-log", "--allow-skip"]) == 0
    err = capsys.readouterr().err
    assert "no vcan0" in err and "ip link add dev vcan0 type vcan" in err


def _start_run(extra: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", "run", SEC52, "--bus", "udp", "--no-log", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_child(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = plant_children(proc.pid)
        if kids:
            return kids[0]
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("plant child never started")


def _gone(pid: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
            state = Path(f"/proc/{pid}/stat").read_text().split()[2]
            if state == "Z":
                return True
        except (ProcessLookupError, FileNotFoundError):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.timing
def test_sigint_sends_safe_command_stops_both_processes_and_exits_130():
    require_private_netns()
    proc = _start_run([])
    child = _wait_for_child(proc)
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 130, err
    assert "run interrupted: safe command sent" in out
    assert _gone(child, 5.0)


@pytest.mark.timing
def test_plant_child_stops_by_itself_when_its_parent_is_killed():
    require_private_netns()
    proc = _start_run([])
    child = _wait_for_child(proc)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    assert _gone(child, 5.0)


def test_frame_ids_from_the_config_are_used_on_the_bus(tmp_path):
    from hil.links.can.bus import parse_bus_spec
    from hil.nodes.runner import run_hil
    from hil.scenario.config import load_scenario

    cfg = tmp_path / "ids.toml"
    cfg.write_text(
        Path(SEC52).read_text()
        + "\n[hil.ids]\nplant_state = 0x300\nactuator_command = 0x301\nfault_truth = 0x302\ncontroller_status = 0x303\n"
    )
    sc = load_scenario(cfg)
    frames = []
    outcome, code = run_hil(
        sc, parse_bus_spec("virtual:ids-test"), True, 0.5, hooks={"on_frame": frames.append}
    )
    assert code == 0 and outcome.stats.cycles == 50
    assert {f["id"] for f in frames if f["direction"] == "rx"} == {0x300, 0x302}
    assert {f["id"] for f in frames if f["direction"] == "tx"} == {0x301, 0x303}


@pytest.mark.parametrize(
    "ids,needle",
    [
        ("plant_state = 0x800", "0..0x7FF"),
        ("plant_state = 0x121", "already used"),
        ("foo = 1", "unknown frame"),
    ],
)
def test_bad_frame_ids_in_config_give_one_line_error(tmp_path, capsys, ids, needle):
    cfg = tmp_path / "badids.toml"
    cfg.write_text(Path(SEC52).read_text() + f"\n[hil.ids]\n{ids}\n")
    assert main(["run", str(cfg), "--bus", "virtual", "--no-log"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "[hil.ids]" in err[0]
