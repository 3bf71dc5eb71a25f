"""The loop over MAVLink: lockstep bit-identical to `hil sim --codec mavlink`, real time at
Ts = 0.01, udp/tcp endpoints, the GCS mirror, loopback-only defaults and one-line errors.

MAVLink stays on 127.0.0.1; the suite runs in a private network namespace, so the ports
here cannot meet another process's."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from hil.links.mavlink.connections import EndpointError, check_exposure, parse_endpoint
from hil.links.open import MavlinkSpec
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import Criterion
from hil.sim.simulate import simulate
from tests.witness import Witness


def spec(endpoint: str | None = None, gcs: str | None = None) -> MavlinkSpec:
    return MavlinkSpec(parse_endpoint(endpoint) if endpoint else None, parse_endpoint(gcs) if gcs else None)


@pytest.fixture(scope="module")
def sim_mavlink(sec52):
    return simulate(sec52, "anneftcs", codec="mavlink")


def test_lockstep_over_mavlink_udp_is_bit_identical_to_mavlink_codec_sim(sec52, sim_mavlink):
    outcome, plant_code = run_hil(sec52, spec(), lockstep=True, duration=None, keep_trace=True)
    assert plant_code == 0
    _, passed, data = summarize(sec52, outcome)
    tr = outcome.trace
    assert len(tr) == 3000 and outcome.stats.cycles == 3000 and outcome.stats.safe_cycles == 0
    assert passed and all(c["passed"] and not c["skipped"] for c in data["criteria"])
    assert tr["u"].tobytes() == sim_mavlink["u"].tobytes()
    assert tr["x1"].tobytes() == sim_mavlink["x1"].tobytes()
    assert tr["x2"].tobytes() == sim_mavlink["x2"].tobytes()
    stats = outcome.port.stats
    assert stats["accepted"] == 6000 and stats["lost"] == 0
    assert sum(v for k, v in stats.items() if k not in ("accepted", "lost")) == 0


def test_mavlink_codec_sim_differs_from_plain_sim_only_by_float32_rounding(sec52, sim_mavlink):
    plain = simulate(sec52, "anneftcs")
    diff = np.max(np.abs(sim_mavlink["x1"] - plain["x1"]))
    assert 0.0 < diff <= 1e-3
    assert not np.array_equal(sim_mavlink["u"], plain["u"])


def test_lockstep_over_tcp_gives_the_same_loop_as_udp(sec52, sim_mavlink):
    outcome, plant_code = run_hil(
        sec52, spec("tcpin:127.0.0.1:14571"), lockstep=True, duration=3.0, keep_trace=True
    )
    assert plant_code == 0 and outcome.stats.cycles == 300
    assert outcome.trace["u"].tobytes() == sim_mavlink["u"][:300].tobytes()


@pytest.mark.timing
def test_realtime_over_mavlink_udp_completes_expected_cycles_and_meets_its_window_criteria(sec52):
    sc = replace(
        sec52,
        criteria=(
            Criterion("max_abs_y", 2.0, 3.0, max=0.05),
            Criterion("max_abs_x2", 0.0, 3.0, max=5.0),
        ),
    )
    with Witness(sc.ts) as w:
        outcome, plant_code = run_hil(sc, spec("udpin:127.0.0.1:14572"), lockstep=False, duration=3.0)
    pauses = w.pauses
    assert pauses is not None
    st = outcome.stats
    assert st.cycles + st.overruns == 300
    # What a pause of the machine costs, and only that (the witness's; a lost peer or a stale
    # link would be SAFE for good); the loop's own late wake-ups and overruns within the witness's.
    assert pauses.stats_excess(st) == {}, f"{st}; {pauses}"
    text, passed, data = summarize(sc, outcome)
    assert passed, text
    assert [c["skipped"] for c in data["criteria"]] == [False, False]
    assert plant_code == 0
    assert st.state_age.percentile(50) < sc.ts


def _listen_udp(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.2)
    return s


def test_vehicle_mirrors_heartbeat_and_attitude_to_the_gcs_endpoint_with_roll_equal_to_x1(sec52):
    gcs = _listen_udp(14573)
    got: list[bytes] = []
    done = threading.Event()

    def collect():
        while not done.is_set():
            with contextlib.suppress(TimeoutError):
                got.append(gcs.recv(65535))

    t = threading.Thread(target=collect)
    t.start()
    try:
        outcome, code = run_hil(
            sec52, spec("udpin:127.0.0.1:14574", gcs="udpout:127.0.0.1:14573"), lockstep=True, duration=2.0,
            keep_trace=True,
        )  # fmt: skip
    finally:
        done.set()
        t.join()
        gcs.close()
    assert code == 0
    parser = mavlink.MAVLink(None, 255, 190)  # an independent decoder: pymavlink's own
    msgs = [m for chunk in got for m in (parser.parse_buffer(chunk) or [])]
    attitude = [m for m in msgs if m.get_type() == "ATTITUDE"]
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(attitude) >= 200  # one per state (the first sent twice)
    assert len(beats) >= 1 and all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in beats)
    rolls = np.array([m.roll for m in attitude[-200:]])
    x1 = outcome.trace["x1"][-200:]
    assert np.max(np.abs(rolls - x1)) <= 1e-6


@pytest.mark.timing
def test_heartbeats_go_out_once_a_second_from_both_nodes(sec52, tmp_path):
    from hil.log.reader import read_log

    log = tmp_path / "hb.mcap"
    out = subprocess.run(
        [sys.executable, "-m", "hil", "run", str(sec52.path), "--bus", "mavlink:udpin:127.0.0.1:14575",
         "--no-gcs", "--duration", "4", "--allow-skip", "--log", str(log)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    frames = read_log(log).mavlink
    tx = [
        f for f in frames if f.get("name") == "HEARTBEAT" and f["direction"] == "tx" and f.get("kind") == "heartbeat"
    ]
    rx = [
        f for f in frames if f.get("name") == "HEARTBEAT" and f["direction"] == "rx" and f.get("kind") == "heartbeat"
    ]
    assert 3 <= len(tx) <= 6  # the controller's own, at 1 Hz over ~4 s (udpin: none before the first state)
    assert 3 <= len(rx) <= 6  # the vehicle's
    assert all(f["sysid"] == 1 and f["compid"] == 1 for f in rx)


def test_non_loopback_endpoint_without_signing_is_refused_unless_insecure():
    ep = parse_endpoint("udpin:0.0.0.0:14560")
    with pytest.raises(EndpointError, match=r"not a loopback address.*--insecure"):
        check_exposure(ep, signed=False, insecure=False)
    check_exposure(ep, signed=True, insecure=False)
    check_exposure(ep, signed=False, insecure=True)
    check_exposure(parse_endpoint("udpin:127.0.0.1:14560"), signed=False, insecure=False)


@pytest.mark.parametrize(
    "endpoint, message",
    [
        ("udpin:127.0.0.1:99999", "expected udpin:HOST:PORT"),
        ("bogus", "expected udpin:HOST:PORT, udpout:HOST:PORT"),
        ("/dev/hil-no-such-tty,57600", "cannot open: No such file or directory"),
        ("udpin:0.0.0.0:14576", "not a loopback address"),
        ("/dev/ttyS0,12345", "unsupported baud rate"),
    ],
)
def test_bad_or_unopenable_endpoint_is_one_line_exit_2(sec52, endpoint, message):
    out = subprocess.run(
        [sys.executable, "-m", "hil", "control", str(sec52.path), "--bus", f"mavlink:{endpoint}", "--duration", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in out.stderr


def test_endpoint_in_use_is_one_line_exit_2(sec52):
    busy = _listen_udp(14577)
    try:
        out = subprocess.run(
            [sys.executable, "-m", "hil", "control", str(sec52.path), "--bus", "mavlink:udpin:127.0.0.1:14577"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        busy.close()
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "Address already in use" in out.stderr


@pytest.mark.timing
def test_plant_gone_mid_run_is_peer_lost_then_the_run_ends_with_exit_4(sec52, tmp_path):
    from hil.log.reader import read_log

    log = tmp_path / "lost.mcap"
    ctrl = subprocess.Popen(
        [sys.executable, "-m", "hil", "control", str(sec52.path), "--bus", "mavlink:udpin:127.0.0.1:14578",
         "--duration", "30", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    gcs = _listen_udp(14579)  # the plant's mirror: its roll is x1, held at x0 until the controller answers
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "plant", str(sec52.path), "--bus", "mavlink:udpout:127.0.0.1:14578",
         "--gcs", "udpout:127.0.0.1:14579", "--duration", "30", "--no-log"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        # Killed once the loop is closed (x1 moves: the plant integrates the controller's
        # commands), however long the two took to start; not after a fixed sleep.
        rolls = _rolls(gcs)
        first = next(rolls)
        next(r for r in rolls if r != first)
        plant.kill()
        _, err = ctrl.communicate(timeout=60)
    finally:
        gcs.close()
        plant.kill()
        ctrl.kill()
    assert ctrl.returncode == 4, err
    assert "no MAVLink message from the peer for 3 s" in err
    contents = read_log(log)
    events = contents.events
    said = [f"{e['mono_time']:.3f} {e['kind']}: {e['message']}" for e in events]
    kinds = [e["kind"] for e in events]
    assert "peer_lost" in kinds and "bus_down_timeout" in kinds, said
    lost = next(e for e in events if e["kind"] == "peer_lost")
    limit = next(e for e in events if e["kind"] == "bus_down_timeout")
    heard = max(f["arrival"] for f in contents.mavlink if f["direction"] == "rx")  # the last message
    safe = [e for e in events if e["kind"] == "mode" and "-> SAFE" in e["message"] and e["mono_time"] > heard]
    # In order on the node's clock: the last message, SAFE (the watchdog, within 3 Ts), peer
    # lost, the run's end; a pause only makes each later (communicate's timeout ends a hang).
    assert safe and heard < safe[0]["mono_time"] < lost["mono_time"] < limit["mono_time"], said
    # And never early: peer lost after 3 s without a message, the run's end once down_for (the
    # silence beyond those 3 s) passed bus_down_timeout (5 s), 8 s after the last message. Not
    # 5 s after the peer_lost event: a cycle may see the silence pass 3 s a little after it did.
    assert lost["mono_time"] - heard >= 3.0 and limit["mono_time"] - heard >= 8.0, said


def _rolls(gcs: socket.socket) -> Iterator[float]:
    """The roll of each ATTITUDE the plant mirrors to ``gcs`` (pymavlink's decoder)."""
    parser = mavlink.MAVLink(None, 255, 190)
    while True:
        with contextlib.suppress(TimeoutError):
            for m in parser.parse_buffer(gcs.recv(65535)) or []:
                if m.get_type() == "ATTITUDE":
                    yield m.roll
