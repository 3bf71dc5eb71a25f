"""Interoperability with MAVLink peers nobody here wrote: MAVProxy as a router between plant
and controller, MAVSDK as a ground station on the vehicle's GCS mirror.

Both peers are PyPI packages that `.ci/run` installs (`tests/peers/install-peers.sh`); a
machine without them skips these tests (CI never does: HIL_REQUIRE_PEERS=1 there makes a
missing peer a failure). Everything stays on 127.0.0.1 inside the suite's private network
namespace."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.log.reader import read_log
from hil.sim.simulate import simulate

pytestmark = pytest.mark.timing  # every test here runs on the wall clock (pyproject.toml: markers)

PEERS = Path(__file__).parent / "peers"
ROUTER_ARGS = [  # tests/peers/README.md: nothing of MAVProxy's own on either side, no files
    "--daemon", "--non-interactive", "--no-state", "--nowait", "--default-modules=",
    "--heartbeat-rate=0", "--streamrate=-1", "--source-system=254", "--source-component=190",
]  # fmt: skip


def _need(found: bool, what: str) -> None:
    if not found:
        if os.environ.get("HIL_REQUIRE_PEERS") == "1":
            pytest.fail(f"{what} is not installed (tests/peers/install-peers.sh)")
        pytest.skip(f"{what} is not installed (tests/peers/install-peers.sh)")


def _hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def _stop_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=3)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass  # it had already exited


def test_lockstep_loop_through_mavproxy_router_equals_the_direct_loop(sec52, tmp_path):
    _need(shutil.which("mavproxy.py") is not None, "MAVProxy")
    log = tmp_path / "routed.mcap"
    home = tmp_path / "home"
    home.mkdir()
    router = subprocess.Popen(
        ["mavproxy.py", "--master=udpin:127.0.0.1:14590", "--out=udpout:127.0.0.1:14591", *ROUTER_ARGS],
        cwd=tmp_path, env={**os.environ, "HOME": str(home)}, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        ctrl = subprocess.Popen(
            _hil("control", str(sec52.path), "--bus", "mavlink:udpin:127.0.0.1:14591", "--lockstep",
                 "--duration", "5", "--allow-skip", "--log", str(log)),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        plant = subprocess.run(
            _hil("plant", str(sec52.path), "--bus", "mavlink:udpout:127.0.0.1:14590", "--lockstep",
                 "--duration", "5", "--no-gcs", "--no-log", "--allow-skip"),
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        out, err = ctrl.communicate(timeout=60)
    finally:
        _stop_group(router)
    assert plant.returncode == 0, plant.stderr
    assert ctrl.returncode == 0, err
    cycles = read_log(log).cycles
    sim = simulate(sec52, "anneftcs", codec="mavlink")
    u = np.array([c["u"] for c in cycles])
    x1 = np.array([c["x1"] for c in cycles])
    assert len(cycles) == 500
    assert u.tobytes() == sim["u"][:500].tobytes() and x1.tobytes() == sim["x1"][:500].tobytes()
    # The router's start-up may cost the first states (the plant re-sends them); nothing else.
    assert "0 in SAFE" in out and "500 with a fresh state" in out
    assert not [
        p for p in tmp_path.rglob("*") if p.suffix in (".tlog", ".raw", ".parm")
    ]  # MAVProxy wrote nothing


def _has_mavsdk() -> bool:
    try:
        import mavsdk
    except ImportError:
        return False
    return int(mavsdk.__version__.split(".")[0]) >= 4


def test_mavsdk_discovers_the_vehicle_and_gets_attitude_at_100_hz_with_roll_equal_to_x1(sec52, tmp_path):
    _need(_has_mavsdk(), "MAVSDK (mavsdk >= 4)")
    log = tmp_path / "gcs.mcap"
    dump = tmp_path / "attitude.json"
    probe = subprocess.Popen(
        [sys.executable, str(PEERS / "mavsdk_probe.py"), "--url", "udpin://127.0.0.1:14592", "--window", "3",
         "--discover-timeout", "30", "--dump", str(dump)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    run = subprocess.run(
        _hil("run", str(sec52.path), "--bus", "mavlink:udpin:127.0.0.1:14593", "--gcs", "udpout:127.0.0.1:14592",
             "--duration", "8", "--allow-skip", "--log", str(log)),
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    out, _ = probe.communicate(timeout=60)
    assert run.returncode == 0, run.stderr
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ok"], result
    assert result["system_id"] == 1
    assert result["rate_hz"] >= 95.0, result
    # Each update's timestamp is the ATTITUDE's time_boot_ms = k Ts: the state x1 of plant step k.
    x1_of_step = {c["plant_step"]: c["x1"] for c in read_log(log).cycles if c.get("x1") is not None}
    updates = json.loads(dump.read_text())
    matched = [
        (roll_deg, x1_of_step[round(t_us / 1e4)])
        for t_us, roll_deg in updates
        if round(t_us / 1e4) in x1_of_step
    ]
    assert len(matched) >= 0.9 * len(updates) >= 250
    err_deg = max(abs(roll_deg - math.degrees(x1)) for roll_deg, x1 in matched)
    assert err_deg <= 1e-4  # float32 on the wire and MAVSDK's degrees
