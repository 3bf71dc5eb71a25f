"""Two real CAN controllers, not vcan: QEMU's emulated SJA1000 (Kvaser PCI) cards under the
guest kernel's ``kvaser_pci``/``sja1000`` drivers, on one emulated bus.

Unlike vcan they have bit timing (``ip link set canX type can bitrate N``), a 10-frame
transmit queue, driver error states and error counters. ``tests/vm/run-in-vm.sh`` makes
them with ``HIL_VM_CAN_CARDS=2`` (``tests/run-all.sh`` does): can0 for the controller, can1
for the plant emulator, as two processes, with candump listening on can0.

Elsewhere (no can0/can1 of type CAN) the tests skip; in a guest given the cards a missing
controller is a failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from hil.links.can.layout import REJECT_REASONS
from hil.log.reader import read_log
from hil.scenario.config import load_scenario
from tests.witness import Witness, own_lateness

ROOT = Path(__file__).resolve().parent.parent
SEC52 = ROOT / "configs" / "paper_sec5_2.toml"
NET = Path("/sys/class/net")
ARPHRD_CAN = 280  # /sys/class/net/IF/type of a CAN interface
CARDS = int(os.environ.get("HIL_VM_CAN_CARDS", "0"))
IDS = {0x120: "PlantState", 0x121: "ActuatorCommand", 0x122: "FaultTruth", 0x123: "ControllerStatus"}


def _is_can(name: str) -> bool:
    kind = NET / name / "type"
    return kind.exists() and int(kind.read_text()) == ARPHRD_CAN and not (NET / name / "tun_flags").exists()


@pytest.fixture(autouse=True)
def require_two_controllers() -> None:
    if _is_can("can0") and _is_can("can1"):
        return
    if CARDS >= 2:
        pytest.fail(f"HIL_VM_CAN_CARDS={CARDS} but can0 and can1 are not both CAN interfaces here")
    pytest.skip("no can0 and can1 (real CAN controllers); run under HIL_VM_CAN_CARDS=2 tests/vm/run-in-vm.sh")


def _hil(*args: str, cwd: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _candump(interface: str, out: Path) -> subprocess.Popen[str]:
    candump = shutil.which("candump")
    if candump is None:
        pytest.fail("candump (can-utils) is not installed: .ci/run installs it")
    # Into a file with a large socket buffer: a descheduled candump must not drop frames.
    with open(out, "w") as f:
        return subprocess.Popen([candump, "-L", "-r", "16777216", interface], stdout=f, text=True)


def _dumped_ids(path: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for line in path.read_text().splitlines():  # "(1700000000.000000) can0 120#0123456789ABCDEF"
        can_id = int(line.split()[2].partition("#")[0], 16)
        counts[can_id] = counts.get(can_id, 0) + 1
    return counts


def _iface_stats(name: str) -> dict[str, int]:
    base = NET / name / "statistics"
    return {k: int((base / k).read_text()) for k in ("tx_packets", "rx_packets", "tx_dropped", "rx_dropped")}


LOCKSTEP_S = 10.0  # 1000 cycles: the first fault phase and its criterion, max |y| over [8, 10)


@pytest.mark.timeout(900)  # an emulated guest on a loaded 2-core host: several ms a cycle
def test_lockstep_over_two_sja1000_controllers_passes_with_no_babbling_and_candump_sees_every_kind(
    tmp_path: Path,
) -> None:
    sc = load_scenario(SEC52)
    d = str(LOCKSTEP_S)
    before = {name: _iface_stats(name) for name in ("can0", "can1")}
    dump = _candump("can0", tmp_path / "candump.log")
    log = tmp_path / "control.mcap"
    try:
        control = _hil("control", str(SEC52), "--bus", "socketcan:can0", "--lockstep", "--duration", d, "--log", str(log), cwd=tmp_path)
        plant = _hil("plant", str(SEC52), "--bus", "socketcan:can1", "--lockstep", "--duration", d, "--no-log", cwd=tmp_path)
        c_out, c_err = control.communicate(timeout=900)
        p_out, p_err = plant.communicate(timeout=120)
    finally:
        dump.terminate()
        dump.wait(timeout=30)
    assert control.returncode == 0, c_out + c_err  # 0: every judged criterion of the scenario passed
    # 10 s judge max |y| over [8, 10) alone; the other five windows lie beyond the run. Both
    # sides say so alike.
    judged_line = "6 criteria: 1 judged, 1 passed, 0 failed, 5 not judged"
    assert judged_line in c_out.splitlines(), c_out
    assert plant.returncode == 0, p_out + p_err
    assert judged_line in p_out.splitlines(), p_out  # the plant judges its side on the same windows
    n = round(LOCKSTEP_S / sc.ts)
    assert f"cycles: {n} run, {n} with a fresh state, 0 overrun (skipped), 0 in SAFE" in c_out, c_out
    # The plant's re-sends and the controller's repeated answers are the lockstep protocol,
    # not a babbling node.
    assert "babbling" not in c_out, c_out
    # The plant's own summary (hil plant judges its side too): no babbling line, its re-sends.
    assert "babbling" not in p_out, p_out
    [start_line] = [line for line in p_out.splitlines() if line.startswith("start: lockstep")]
    resends = int(start_line.rsplit("(", 1)[1].split(" re-sends")[0])
    assert f"steps: {round(LOCKSTEP_S / sc.ts)} run, " in p_out, p_out
    summary = read_log(log).summary
    assert summary is not None and summary["frames"]["babbling_onsets"] == 0
    # Nothing refused but the copies of re-sent states (stale: AUTOSAR's REPEATED), at most
    # one per plant re-send; no lost frame, no CRC or plausibility reject on the real wire.
    frames = summary["frames"]
    refused = {k: frames[k] for k in REJECT_REASONS if frames.get(k) and k not in ("stale", "sync")}
    assert refused == {} and frames["lost"] == 0, frames
    assert frames.get("stale", 0) <= resends, (frames, resends)
    assert summary["passed"] is True
    assert summary["criteria_counts"] == {"total": 6, "judged": 1, "passed": 1, "failed": 0, "not_judged": 5}
    judged = {c["criterion"]: c for c in summary["criteria"] if not c["skipped"]}
    assert list(judged) == ["max_abs_y over [8, 10) s <= 0.05"], summary["criteria"]  # the rest lie beyond 10 s
    assert judged["max_abs_y over [8, 10) s <= 0.05"]["passed"] is True
    counts = _dumped_ids(tmp_path / "candump.log")
    # candump on can0 sees the plant's frames from the wire and the controller's own (echo).
    assert set(counts) == set(IDS), {hex(k): v for k, v in counts.items()}
    assert counts[0x120] >= n and counts[0x121] >= n, counts  # every state answered, re-sends extra
    after = {name: _iface_stats(name) for name in ("can0", "can1")}
    for name in ("can0", "can1"):
        assert after[name]["tx_dropped"] == before[name]["tx_dropped"], (name, before[name], after[name])
    # Each controller received what the other sent (one bus, two cards).
    sent_by_plant = after["can1"]["tx_packets"] - before["can1"]["tx_packets"]
    got_by_control = after["can0"]["rx_packets"] - before["can0"]["rx_packets"]
    assert sent_by_plant == got_by_control >= 2 * n, (sent_by_plant, got_by_control)


REALTIME_TS = 0.05  # the emulated guest cannot keep a real-time loop at Ts = 0.01 s
REALTIME_S = 20.0


def _realtime_scenario(tmp_path: Path) -> Path:
    """Sec. 5.2 at the guest's Ts (0.05 s, 50 substeps), 20 s: the criteria up to 20 s judged."""
    text = SEC52.read_text()
    for old, new in (("duration = 30.0", f"duration = {REALTIME_S}"), ("ts = 0.01 ", f"ts = {REALTIME_TS} "), ("substeps = 10 ", "substeps = 50 ")):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "sec52_ts005.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(900)
def test_realtime_over_two_sja1000_controllers_refuses_no_genuine_frame_and_probe_reads_the_bus(
    tmp_path: Path,
) -> None:
    """Real time at Ts = 0.05 s: the change limits are per second, so no genuine state or
    command is refused at the slower rate; ``hil probe`` on can0 (a third listener, sending
    nothing) names the four ids with every frame of the run, the card's state and a bus clock
    near the host's."""
    import json

    scenario = _realtime_scenario(tmp_path)
    log = tmp_path / "control.mcap"
    d = str(REALTIME_S)  # hil control in real time runs until stopped without one
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    # The probe first, listening longer than the run: an interpreter's start in the emulated
    # guest takes from 6 to 45 s when three start at once, so no shorter window is sure to
    # fall inside the run. Its rates are per id, from that id's first to its last frame.
    probing = subprocess.Popen(
        [sys.executable, "-m", "hil", "probe", "--bus", "socketcan:can0", "--duration", str(REALTIME_S + 40), "--json"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    with Witness(REALTIME_TS) as w:  # in the guest, beside the run: its pauses are the guest's
        control = _hil("control", str(scenario), "--bus", "socketcan:can0", "--duration", d, "--log", str(log), cwd=tmp_path)
        plant = _hil("plant", str(scenario), "--bus", "socketcan:can1", "--duration", d, "--no-log", cwd=tmp_path)
        try:
            c_out, c_err = control.communicate(timeout=600)
            p_out, p_err = plant.communicate(timeout=120)
        finally:
            control.kill()
            plant.kill()
    try:
        probe_out, probe_err = probing.communicate(timeout=300)
    finally:
        probing.kill()
    pauses = w.pauses
    assert pauses is not None
    assert probing.returncode == 0, probe_out + probe_err  # every message of the layout present
    report = json.loads(probe_out)
    seen = {i["id"]: i for i in report["ids"]}
    assert set(IDS) <= set(seen), seen
    # Every frame on can0 went by the probe (a third listener, from before the run's start to
    # after its end): each the controller sent, and each it received and more (the plant's x0
    # before the controller listened). Counts, not rates: how fast they came is the emulated
    # guest's business (an overrun there skips whole periods).
    frames_logged = read_log(log).frames
    sent = Counter(f["id"] for f in frames_logged if f["direction"] == "tx")
    received = Counter(f["id"] for f in frames_logged if f["direction"] == "rx")
    probed = {can_id: seen[can_id]["frames"] for can_id in IDS}
    assert {i: probed[i] for i in (0x121, 0x123)} == {i: sent[i] for i in (0x121, 0x123)}, (probed, sent)
    assert all(probed[i] >= received[i] > 0 for i in (0x120, 0x122)), (probed, received)
    for can_id in IDS:
        assert report["messages"][seen[can_id]["kind"]]["crc_bad"] == 0
    assert abs(report["clock"]["drift_ppm"]) < 500, report["clock"]  # SocketCAN stamps on the host clock
    link = report["interface"]["ip_link"]
    assert link["can_state"] == "ERROR-ACTIVE" and link["bitrate"] == 500000 and link["qlen"] == 10, link

    # An emulated guest may miss a real-time deadline and so a criterion (exit 1); what it
    # must never do is refuse a genuine frame.
    assert control.returncode in (0, 1), c_out + c_err
    assert plant.returncode in (0, 1), p_out + p_err  # the plant judges its side the same way
    summary = read_log(log).summary
    assert summary is not None
    frames = summary["frames"]
    refused = {k: frames[k] for k in REJECT_REASONS if frames.get(k) and k not in ("sync",)}
    assert refused == {}, frames
    cycles = read_log(log).cycles
    timing = summary["timing"]
    n = round(REALTIME_S / REALTIME_TS)
    assert len(cycles) == timing["cycles"] and timing["cycles"] + timing["overruns"] == n, timing
    # Under emulation hil's loop is not real time at Ts 0.05 (a cycle's compute in the guest:
    # p99 57 ms, max 113 ms; 4 overruns where the witness beside it saw no pause over Ts/2): its
    # timing is not what this test is about, so neither the witness nor a fixed number excuses
    # anything here. What holds whatever the timing: a cycle without a fresh state is one whose
    # state came early (counted skipped), one in SAFE, or the first few.
    figures = f"{timing}; {own_lateness(c_out, plant=p_out)}; {pauses}"
    print(f"\nreal CAN, real time: {figures}")
    unfed = timing["cycles"] - timing["stepped"]
    assert unfed <= timing["skipped_states"] + timing["safe_cycles"] + 5, figures
