"""MAVLink security: signing end to end, the key never leaking, hostile input during a run,
an injector unable to steal a udpin link, and the loop over a serial line (a pty pair).

Every test runs on 127.0.0.1 inside the suite's private network namespace (tests/netns.sh)."""

from __future__ import annotations

import contextlib
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from hil.links.mavlink.codec import MavlinkCodec, MavlinkSettings, load_signing_key
from hil.links.mavlink.connections import parse_endpoint
from hil.links.open import MavlinkSpec
from hil.log.reader import read_log
from hil.log.runlog import close_run_log, logged_run, open_run_log
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import load_scenario
from hil.sim.simulate import simulate
from hil.values import PlantState

ROOT = Path(__file__).resolve().parent.parent
RAW_KEY = bytes(range(0x41, 0x41 + 32))  # 32 bytes: the key itself
PASSPHRASE = "correct horse battery staple hil"
WRONG_PASSPHRASE = "not the key the controller holds"


def scenario_text(key_file: str | None = "key", hil: str = "") -> str:
    """paper_sec5_2 without its criteria (their windows lie beyond these short runs), plus tables."""
    text = (ROOT / "configs" / "paper_sec5_2.toml").read_text().split("# Pass criteria")[0]
    if hil:
        text += f"\n[hil]\n{hil}\n"
    if key_file is not None:
        text += f'\n[mavlink]\nsigning_key_file = "{key_file}"\n'
    return text


def write_scenario(
    d: Path, key: bytes | str | None, hil: str = "", mode: int = 0o600, name: str = "sc.toml"
) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    if key is not None:
        kf = d / "key"
        kf.write_bytes(key if isinstance(key, bytes) else key.encode() + b"\n")
        kf.chmod(mode)
    path = d / name
    path.write_text(scenario_text("key" if key is not None else None, hil))
    return path


def spec(endpoint: str) -> MavlinkSpec:
    return MavlinkSpec(parse_endpoint(endpoint), None)


def hil_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


@pytest.fixture(scope="module")
def sim_mavlink(sec52):
    return simulate(sec52, "anneftcs", codec="mavlink")


# --------------------------------------------------------------------------- 1. signing end to end


@pytest.fixture(scope="module", params=["raw_key", "passphrase"])
def signed_run(request, tmp_path_factory):
    """A lockstep run of 3 s with the same key at both ends, logged to MCAP as `hil run --log`."""
    d = tmp_path_factory.mktemp(request.param)
    secret = RAW_KEY if request.param == "raw_key" else PASSPHRASE
    sc = load_scenario(write_scenario(d, secret))
    log = d / "signed.mcap"
    port = 14601 if request.param == "raw_key" else 14602
    sp = spec(f"udpin:127.0.0.1:{port}")
    rec = open_run_log(sc, log, run_kind="lockstep", bus=sp.describe(), lockstep="True")
    outcome, code = logged_run(
        rec, lambda hooks: run_hil(sc, sp, lockstep=True, duration=3.0, keep_trace=True, hooks=hooks)
    )
    text, _, data = summarize(sc, outcome)
    close_run_log(rec, data)
    key = load_signing_key(d / "key")
    return {
        "sc": sc,
        "outcome": outcome,
        "code": code,
        "log": log,
        "secret": secret,
        "key": key,
        "text": text,
    }


@pytest.mark.timing
def test_signed_lockstep_run_is_bit_identical_to_the_sim_and_every_logged_packet_is_signed(
    signed_run, sim_mavlink
):
    outcome = signed_run["outcome"]
    assert signed_run["code"] == 0
    assert outcome.port.codec.signing
    assert outcome.stats.cycles == 300 and outcome.stats.safe_cycles == 0
    assert outcome.trace["u"].tobytes() == sim_mavlink["u"][:300].tobytes()
    assert outcome.trace["x1"].tobytes() == sim_mavlink["x1"][:300].tobytes()
    stats = outcome.port.stats
    assert stats["accepted"] == 600 and stats["lost"] == 0
    assert sum(v for k, v in stats.items() if k not in ("accepted", "lost")) == 0
    frames = read_log(signed_run["log"]).mavlink
    tx = [f for f in frames if f["direction"] == "tx"]
    rx = [f for f in frames if f["direction"] == "rx"]
    assert len(tx) >= 4 * 300 and len(rx) >= 2 * 300  # command + 3 status packets; state + fault truth
    raw = [bytes.fromhex(f["data"]) for f in frames]
    assert sum(1 for p in raw if p[0] == 0xFD and p[2] & 0x01) == len(frames)
    assert [f["reject"] for f in rx if f.get("reject") is not None] == ["repeated"]  # the first state's copy


def test_signing_key_appears_nowhere_in_log_summary_or_reprs(signed_run):
    key, secret = signed_run["key"], signed_run["secret"]
    needles = [key, key.hex().encode(), key.hex().upper().encode()]
    if isinstance(secret, str):
        needles.append(secret.encode())
    blob = signed_run["log"].read_bytes()
    assert [n for n in needles if n in blob] == []
    contents = read_log(signed_run["log"])
    assert contents.summary is not None and contents.summary["frames"]["accepted"] == 600
    text = repr(contents.summary) + repr(contents.metadata) + signed_run["text"]
    port = signed_run["outcome"].port
    text += repr(signed_run["sc"].mavlink) + repr(port.codec.settings) + repr(port.codec) + repr(port)
    text += repr(port.stats) + MavlinkSpec().describe()
    assert [n for n in needles if n.decode("latin-1") in text] == []
    assert "signed" in repr(port.codec)


def _wait(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    finally:
        proc.kill()


@pytest.mark.parametrize(
    "plant_key, reason",
    [(WRONG_PASSPHRASE, "bad_signature"), (None, "unsigned")],
    ids=["wrong_key", "unsigned_plant"],
)
@pytest.mark.timing
def test_controller_rejects_every_state_of_a_wrongly_signed_plant_and_exits_2_in_one_line(
    tmp_path, plant_key, reason
):
    port = 14611 if reason == "bad_signature" else 14612
    hil = "start_timeout = 2.0"
    plant_sc = write_scenario(tmp_path / "plant", plant_key, hil)
    ctrl_sc = write_scenario(tmp_path / "ctrl", PASSPHRASE, hil)
    if plant_key is not None:
        assert plant_sc.read_text() == ctrl_sc.read_text()  # the two scenarios differ only in the key
    log = tmp_path / "ctrl.mcap"
    ctrl = subprocess.Popen(
        hil_cmd("control", str(ctrl_sc), "--bus", f"mavlink:udpin:127.0.0.1:{port}", "--duration", "5",
                "--log", str(log)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    plant = subprocess.Popen(
        hil_cmd("plant", str(plant_sc), "--bus", f"mavlink:udpout:127.0.0.1:{port}", "--no-gcs",
                "--duration", "30", "--no-log"),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        _, err = _wait(ctrl, 60)
    finally:
        plant.kill()
        plant.wait()
    assert ctrl.returncode == 2, err  # hil.exitcodes.USAGE: "usage, configuration or bus error"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("hil: error: no PlantState received for 2 s")
    contents = read_log(log)
    rx = [f for f in contents.mavlink if f["direction"] == "rx"]
    assert len(rx) >= 100  # 100 states/s (and fault truths, heartbeats) for 2 s
    assert sum(f.get("reject") == reason for f in rx) == len(rx)  # 0 accepted
    assert f"{len(rx)} MAVLink packets received, all rejected ({reason} {len(rx)})" in lines[0]
    assert "signing_key_file" in lines[0]
    assert [e["message"] for e in contents.events if e["kind"] == "mode"] == ["INIT -> STOPPED: run ended"]
    assert [f for f in contents.mavlink if f["direction"] == "tx"] == []  # udpin: no accepted peer
    assert contents.cycles == []  # never left INIT: not one cycle ran


@pytest.mark.timing
def test_plant_switching_to_a_wrong_key_mid_run_puts_the_controller_in_safe_within_3_cycles(tmp_path):
    port = 14621
    ctrl_sc = write_scenario(tmp_path, PASSPHRASE)
    log = tmp_path / "switch.mcap"
    ctrl = subprocess.Popen(
        hil_cmd("control", str(ctrl_sc), "--bus", f"mavlink:udpin:127.0.0.1:{port}", "--duration", "3",
                "--log", str(log), "--allow-skip"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    good = MavlinkCodec(MavlinkSettings(signing_key=load_signing_key(tmp_path / "key")), "plant", 0.01)
    bad = MavlinkCodec(MavlinkSettings(signing_key=bytes(32)), "plant", 0.01)  # a wrong key
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    commands = bad_sent = 0
    after_run = None  # states sent since the first command (the controller is in RUN)
    try:
        k, t_next, end = 0, time.monotonic(), time.monotonic() + 30
        while time.monotonic() < end and ctrl.poll() is None:
            codec = good if after_run is None or after_run < 100 else bad
            state = PlantState(0.1 * np.sin(0.05 * k), 0.0, False)
            for _, raw in codec.encode(state, k):
                with contextlib.suppress(ConnectionRefusedError):
                    sock.sendto(raw, ("127.0.0.1", port))
            bad_sent += codec is bad
            if after_run is not None:
                after_run += 1
            if after_run is not None and after_run >= 200:
                break
            k += 1
            t_next += 0.01
            while (wait := t_next - time.monotonic()) > 0:
                if select.select([sock], [], [], wait)[0]:
                    with contextlib.suppress(OSError):
                        for d in good.feed(sock.recv(65535), datagram=True):
                            if d.kind == "actuator_command" and d.ok:
                                commands += 1
                                if after_run is None:
                                    after_run = 0
        _, err = _wait(ctrl, 60)
    finally:
        sock.close()
        ctrl.kill()
    assert ctrl.returncode == 0, err
    assert "Traceback" not in err and bad_sent == 100 and commands >= 95
    contents = read_log(log)
    cycles = contents.cycles
    stepped_run = [c["cycle"] for c in cycles if c["stepped"] and c["mode"] == "RUN"]
    last_good = stepped_run[-1]
    first_safe = next(c["cycle"] for c in cycles if c["cycle"] > last_good and c["mode"] == "SAFE")
    assert 1 <= first_safe - last_good <= 3
    assert len(stepped_run) >= 50  # the scripted plant's 10 ms are only as regular as Python sleeps
    modes = [e for e in contents.events if e["kind"] == "mode"]
    assert [e["message"].split(":")[0] for e in modes] == ["INIT -> RUN", "RUN -> SAFE", "SAFE -> STOPPED"]
    assert "watchdog" in modes[1]["message"]
    assert contents.summary["frames"]["bad_signature"] == 100
    assert contents.summary["frames"]["accepted"] >= 100


# --------------------------------------------------------------------------- 2. key file permissions


@pytest.mark.parametrize("command", ["control", "plant", "run"])
def test_group_readable_key_file_draws_exactly_one_warning_line_naming_it_and_chmod_600(tmp_path, command):
    sc = write_scenario(tmp_path, PASSPHRASE, "start_timeout = 1.0", mode=0o644)
    bus = {
        "control": "udpin:127.0.0.1:14631",
        "plant": "udpout:127.0.0.1:14632",
        "run": "udpin:127.0.0.1:14633",
    }
    args = ["--bus", f"mavlink:{bus[command]}", "--duration", "0.5", "--no-log"]
    if command == "plant":
        args.append("--no-gcs")
    if command == "run":
        args += ["--lockstep", "--no-gcs"]
    out = subprocess.run(hil_cmd(command, str(sc), *args), capture_output=True, text=True, timeout=60)
    key_file = tmp_path / "key"
    warnings = [line for line in out.stderr.splitlines() if "warning" in line.lower()]
    assert warnings == [
        f"hil: warning: signing key file {key_file} is readable by group or others (mode 644); "
        f"run: chmod 600 {key_file}"
    ], out.stderr
    assert "SigningKeyWarning" not in out.stderr and "warnings.warn" not in out.stderr
    # control: no plant there (peer lost, 2); plant: no controller answers within start_timeout (1)
    expected = {"control": 2, "plant": 1, "run": 0}[command]
    assert out.returncode == expected, out.stderr


def test_unreadable_signing_key_file_is_one_line_exit_2(tmp_path):
    sc = write_scenario(tmp_path, None)
    sc.write_text(scenario_text("missing-key"))
    out = subprocess.run(
        hil_cmd("control", str(sc), "--bus", "mavlink:udpin:127.0.0.1:14634", "--duration", "1"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "[mavlink]: signing key file" in lines[0] and "No such file" in lines[0]


# --------------------------------------------------------------------------- 3. hostile input


def _hostile_datagrams(rng: random.Random) -> dict[str, list[bytes]]:
    """Datagrams of each kind; counts per kind differ so that a mix-up shows."""
    peer = MavlinkCodec(MavlinkSettings(), "plant", 0.01)  # the expected vehicle, sysid 1 compid 1
    other = MavlinkCodec(MavlinkSettings(vehicle_sysid=2), "plant", 0.01)
    state = PlantState(0.5, -0.25, False)
    noise = bytes(b for b in range(256) if b not in (0xFD, 0xFE))  # no magic: one garbage run each
    out: dict[str, list[bytes]] = {
        k: [] for k in ("garbage", "truncated", "bad_crc", "mavlink1", "other_system")
    }
    for _ in range(23):
        out["garbage"].append(bytes(rng.choice(noise) for _ in range(rng.randint(1, 300))))
    for i in range(17):
        [(_, raw)] = peer.encode(state, 5000 + i)
        out["truncated"].append(raw[: rng.randint(1, len(raw) - 1)])
    for i in range(19):
        [(_, raw)] = peer.encode(state, 6000 + i)
        b = bytearray(raw)
        b[-1 - rng.randint(0, 1)] ^= 0xFF  # one of the two CRC bytes
        out["bad_crc"].append(bytes(b))
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3
    )
    for i in range(13):
        mav = mavlink.MAVLink(None, 1, 1)
        mav.seq = i
        out["mavlink1"].append(hb.pack(mav, force_mavlink1=True))
    for i in range(29):
        [(_, raw)] = other.encode(state, 100 + i)
        out["other_system"].append(raw)
    return out


@pytest.mark.timing
def test_hostile_datagrams_during_a_lockstep_run_are_counted_by_reason_and_the_loop_stays_bit_identical(
    sec52, sim_mavlink
):
    port = 14641
    batches = _hostile_datagrams(random.Random(7))
    injector = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    injector.bind(("127.0.0.1", 0))
    go, sent = threading.Event(), threading.Event()

    def inject() -> None:
        go.wait(30)
        items = [d for batch in batches.values() for d in batch]
        random.Random(8).shuffle(items)
        for d in items:
            injector.sendto(d, ("127.0.0.1", port))
            time.sleep(0.0005)
        sent.set()

    def on_cycle(rec):
        if rec["cycle"] == 20:
            go.set()
        if rec["cycle"] == 250:
            assert sent.wait(30)  # every datagram goes in mid-run

    t = threading.Thread(target=inject)
    t.start()
    try:
        outcome, code = run_hil(
            sec52, spec(f"udpin:127.0.0.1:{port}"), lockstep=True, duration=3.0, keep_trace=True,
            hooks={"on_cycle": on_cycle},
        )  # fmt: skip
        t.join()
        injector.settimeout(0.3)
        stolen = 0
        with contextlib.suppress(TimeoutError):
            while True:
                stolen += len(injector.recv(65535))
    finally:
        go.set()
        t.join()
        injector.close()
    assert code == 0 and sent.is_set()
    assert outcome.stats.cycles == 300 and outcome.stats.safe_cycles == 0
    assert outcome.trace["u"].tobytes() == sim_mavlink["u"][:300].tobytes()
    assert outcome.trace["x2"].tobytes() == sim_mavlink["x2"][:300].tobytes()
    stats = outcome.port.stats
    assert {r: stats[r] for r in batches} == {r: len(b) for r, b in batches.items()}
    assert {r: len(b) for r, b in batches.items()} == {
        "garbage": 23, "truncated": 17, "bad_crc": 19, "mavlink1": 13, "other_system": 29,
    }  # fmt: skip
    assert stats["accepted"] == 600 and stats["lost"] == 0
    assert stolen == 0  # not one reply went to the injector
    assert outcome.stats.resent_commands == 1  # only the answer to the first state's routine copy


def test_random_bytes_with_mavlink_magic_are_one_reject_per_datagram(sec52):
    """Unfiltered noise may hold 0xFD/0xFE: each datagram is still one discarded run (garbage,
    truncated or bad_crc, by its first failed candidate), as ``feed`` documents."""
    codec = MavlinkCodec(MavlinkSettings(), "controller", 0.01)
    rng = random.Random(3)
    for _ in range(500):
        codec.feed(bytes(rng.randrange(256) for _ in range(rng.randint(1, 120))), datagram=True)
    assert codec.stats["garbage"] + codec.stats["truncated"] + codec.stats["bad_crc"] == 500
    assert codec.stats["accepted"] == 0


def test_injector_sending_first_cannot_take_the_udpin_reply_address():
    from hil.links.mavlink.connections import Pipe
    from hil.links.mavlink.port import MavlinkPort

    port = 14642
    pipe = Pipe(parse_endpoint(f"udpin:127.0.0.1:{port}"))
    mport = MavlinkPort(pipe, MavlinkCodec(MavlinkSettings(), "controller", 0.01), ("plant_state",))
    injector = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plant = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        injector.sendto(b"\x00" * 40, ("127.0.0.1", port))
        other = MavlinkCodec(MavlinkSettings(vehicle_sysid=2), "plant", 0.01)
        injector.sendto(other.encode(PlantState(0.1, 0.0, False))[0][1], ("127.0.0.1", port))
        assert mport.receive(0.2) is None and not pipe.can_send
        vehicle = MavlinkCodec(MavlinkSettings(), "plant", 0.01)
        plant.sendto(vehicle.encode(PlantState(0.1, 0.0, False))[0][1], ("127.0.0.1", port))
        assert mport.receive(1.0) is not None and pipe.can_send
        injector.sendto(other.encode(PlantState(0.2, 0.0, False))[0][1], ("127.0.0.1", port))
        assert mport.receive(0.2) is None
        assert pipe.write(b"answer")
        plant.settimeout(1.0)
        injector.settimeout(0.2)
        assert plant.recv(100) == b"answer"
        with pytest.raises(TimeoutError):
            injector.recv(100)
        assert mport.stats["garbage"] == 1 and mport.stats["other_system"] == 2
    finally:
        for s in (injector, plant):
            s.close()
        mport.close()


# --------------------------------------------------------------------------- 4. serial over a pty pair


def _relay(a: int, b: int, stop: threading.Event) -> None:
    while not stop.is_set():
        readable, _, _ = select.select([a, b], [], [], 0.05)
        for fd in readable:
            try:
                data = os.read(fd, 65536)
            except OSError:
                return  # EIO: the other side is gone
            os.write(b if fd == a else a, data)


def test_lockstep_over_a_serial_pty_pair_is_bit_identical_to_the_sim(sec52, sim_mavlink, tmp_path):
    m1, s1 = os.openpty()
    m2, s2 = os.openpty()
    for fd in (s1, s2):
        tty.setraw(fd)  # no echo before hil opens it (hil sets raw itself too)
    stop = threading.Event()
    relay = threading.Thread(target=_relay, args=(m1, m2, stop), daemon=True)
    relay.start()
    log = tmp_path / "serial.mcap"
    path = str(sec52.path)
    try:
        ctrl = subprocess.Popen(
            hil_cmd("control", path, "--bus", f"mavlink:{os.ttyname(s2)},115200", "--lockstep",
                    "--duration", "2", "--log", str(log), "--allow-skip"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        plant = subprocess.Popen(
            hil_cmd("plant", path, "--bus", f"mavlink:serial:{os.ttyname(s1)}:115200", "--lockstep",
                    "--duration", "2", "--no-gcs", "--no-log", "--allow-skip"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        _, err = _wait(ctrl, 90)
        _, perr = _wait(plant, 30)
    finally:
        stop.set()
        relay.join(2)
        for fd in (m1, s1, m2, s2):
            os.close(fd)
    assert ctrl.returncode == 0, err
    assert plant.returncode == 0, perr
    cycles = read_log(log).cycles
    assert len(cycles) == 200
    u = np.array([c["u"] for c in cycles])
    assert u.tobytes() == sim_mavlink["u"][:200].tobytes()
    summary = read_log(log).summary
    assert summary["frames"]["accepted"] == 400 and summary["frames"]["lost"] == 0
    assert sum(summary["frames"][r] for r in ("garbage", "truncated", "bad_crc")) == 0
