"""A udpin end locked to one peer address (issue 17, item 4).

A second local sender that claims the vehicle's sysid (HEARTBEATs, then plausible
HIL_STATE_QUATERNION at 200 Hz, built with pymavlink) gets nothing from the controller and
every one of its packets is counted ``other_peer``; the loop does not notice. When the
genuine plant is killed, the lock moves to a new address only after the peer-lost time
(3 s) and a few accepted packets from it.

MAVLink stays on 127.0.0.1; the suite runs in a private network namespace
(tests/netns.sh)."""

from __future__ import annotations

import math
import select
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from hil.links.mavlink.connections import parse_endpoint
from hil.links.mavlink.port import HANDOVER_AFTER, PEER_LOST_AFTER
from hil.links.open import MavlinkSpec
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import Criterion

TS_US = 10_000  # the scenario's Ts = 0.01 s, as time_usec steps


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket) -> list[bytes]:
    got = []
    while True:
        try:
            got.append(sock.recv(65535))
        except BlockingIOError:
            return got


def impostor_main(target: int, gcs_port: int, rate: float, beats: int, wait: float) -> None:
    """Sends as the vehicle (sysid 1, compid 1) from its own port at ``rate`` Hz until stdin
    closes: ``beats`` HEARTBEATs, then states that continue the genuine ones (read from the
    vehicle's ATTITUDE on the GCS mirror: roll = x1, rollspeed = x2, time_boot_ms = k Ts), a
    HEARTBEAT once a second among them. Starts ``wait`` s after the first ATTITUDE (the
    plant is the controller's peer by then). Prints one JSON line: what it sent, when it
    got datagrams (monotonic), and the GCS mirror's counts. A process of its own: in the
    test's interpreter it would take the GIL from the controller's loop."""
    import json
    import os

    sock, gcs = _udp(), _udp(gcs_port)
    parser = mavlink.MAVLink(None, 255, 190)
    mav = mavlink.MAVLink(None, 1, 1)
    seen = {"ATTITUDE": 0, "HEARTBEAT": 0}
    last = {"k": 0, "x1": 0.0, "x2": 0.0, "at": 0.0}
    received: list[float] = []
    sent, first, n, t0 = 0, None, 0, None
    stdin = sys.stdin.fileno()
    os.set_blocking(stdin, False)
    print("ready", flush=True)  # both sockets bound: the GCS mirror's first packet is not missed

    def mirror() -> None:
        for chunk in _drain(gcs):
            for m in parser.parse_buffer(chunk) or []:
                kind = m.get_type()
                seen[kind] = seen.get(kind, 0) + 1
                if kind == "ATTITUDE":
                    last.update(k=round(m.time_boot_ms / 10), x1=m.roll, x2=m.rollspeed, at=time.monotonic())

    while True:
        now = time.monotonic()
        due = t0 + n / rate if t0 is not None else now + 0.005
        readable, _, _ = select.select([sock, gcs, stdin], [], [], max(0.0, due - now))
        now = time.monotonic()
        if sock in readable:
            received += [now for _ in _drain(sock)]
        if gcs in readable:
            mirror()
            if first is None and seen["ATTITUDE"]:
                first = now
        if stdin in readable and not os.read(stdin, 100):
            break
        if t0 is None:
            if first is not None and now - first >= wait:
                t0 = now
                print("started", flush=True)
            continue
        if now < due:
            continue
        if n < beats or n % int(rate) == 0:
            msg = mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0,
                mavlink.MAV_STATE_ACTIVE, 3,
            )  # fmt: skip
        else:
            k = last["k"] + 1 + int((now - last["at"]) / 0.01)  # ahead of the plant's next state
            x1, x2 = last["x1"], last["x2"]
            q = [math.cos(x1 / 2), math.sin(x1 / 2), 0.0, 0.0]
            msg = mavlink.MAVLink_hil_state_quaternion_message(
                k * TS_US, q, x2, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        sock.sendto(msg.pack(mav), ("127.0.0.1", target))
        mav.seq = (mav.seq + 1) & 0xFF
        sent += 1
        n += 1
    end = time.monotonic() + 0.3  # anything still on its way
    while time.monotonic() < end:
        select.select([sock], [], [], 0.05)
        received += [time.monotonic() for _ in _drain(sock)]
    mirror()
    print(json.dumps({"sent": sent, "started": t0, "received": received, "gcs": seen}), flush=True)


class Impostor:
    """``impostor_main`` in a child process; ``finish()`` closes its stdin and reads its report."""

    def __init__(self, target: int, gcs_port: int, rate: float = 200.0, beats: int = 40, wait: float = 0.2):
        self.beats = beats
        args = [str(a) for a in (target, gcs_port, rate, beats, wait)]
        self.proc = subprocess.Popen(
            [sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.report: dict = {}
        self._expect("ready", 30)

    def _expect(self, line: str, timeout: float) -> None:
        readable, _, _ = select.select([self.proc.stdout], [], [], timeout)
        assert readable and self.proc.stdout.readline().strip() == line, f"the impostor never said {line!r}"

    def wait_started(self, timeout: float) -> None:
        """Until it sends (the plant's states reached the GCS mirror ``wait`` s before)."""
        self._expect("started", timeout)

    def stop(self) -> None:
        """Stop sending (its stdin closes); it drains 0.3 s more, then reports."""
        if not self.proc.stdin.closed:
            self.proc.stdin.close()

    def finish(self) -> dict:
        if not self.report:
            import json

            self.stop()
            out = self.proc.stdout.read()
            self.proc.wait(10)
            self.report = json.loads(out.strip().splitlines()[-1])
        return self.report


@pytest.mark.timing
def test_second_sender_with_the_vehicles_sysid_gets_nothing_and_is_counted_other_peer(sec52, tmp_path):
    from hil.cli import main
    from hil.log.runlog import close_run_log, open_run_log, recorder_hooks

    ctrl_port, gcs_port = 14681, 14682
    sc = replace(
        sec52,
        criteria=(
            Criterion("max_abs_y", 8.0, 10.0, max=0.05),
            Criterion("max_abs_x2", 0.0, 10.0, max=5.0),
        ),
    )
    impostor = Impostor(ctrl_port, gcs_port)
    frames_other_peer = 0
    events: list[dict] = []

    log = tmp_path / "impostor.mcap"
    recorder = open_run_log(sc, log, run_kind="realtime", bus="mavlink", lockstep="False")
    logged = recorder_hooks(recorder)

    def on_cycle(rec):
        logged["on_cycle"](rec)
        if rec["cycle"] == 950:  # stop before the controller closes its socket: every packet counted
            impostor.stop()

    def on_frame(rec):
        nonlocal frames_other_peer
        logged["on_frame"](rec)
        frames_other_peer += rec["direction"] == "rx" and rec["reject"] == "other_peer"

    def on_event(rec):
        logged["on_event"](rec)
        events.append(rec)

    try:
        outcome, plant_code = run_hil(
            sc, MavlinkSpec(parse_endpoint(f"udpin:127.0.0.1:{ctrl_port}"), parse_endpoint(f"udpout:127.0.0.1:{gcs_port}")),
            lockstep=False, duration=10.0,
            hooks={**logged, "on_cycle": on_cycle, "on_frame": on_frame, "on_event": on_event},
        )  # fmt: skip
    finally:
        report = impostor.finish()
    assert plant_code == 0
    st = outcome.stats
    text, passed, data = summarize(sc, outcome)
    close_run_log(recorder, data)
    stats = outcome.port.stats
    sent = report["sent"]
    print(
        f"impostor sent {sent} ({impostor.beats} heartbeats first), received {len(report['received'])}; "
        f"other_peer {stats['other_peer']}, frames {frames_other_peer}; accepted {stats['accepted']}; "
        f"gcs {report['gcs']}; cycles {st.cycles}, overruns {st.overruns}, SAFE {st.safe_cycles}"
    )
    assert st.cycles >= 990 and st.safe_cycles == 0, text
    assert passed, text
    # both windows lie within the 10 s: judged, not passed for being skipped
    assert "\n2 criteria: 2 judged, 2 passed, 0 failed, 0 not judged\n" in text, text
    assert data["criteria_counts"] == {"total": 2, "judged": 2, "passed": 2, "failed": 0, "not_judged": 0}
    assert sent >= 1500  # 200 Hz for ~9 s
    assert report["received"] == []  # not one packet of the controller's went to it
    # Every packet it sent is counted, whatever it carried (it started after the lock was taken).
    assert stats["other_peer"] == sent == frames_other_peer
    assert f"other_peer {sent}" in text  # the summary's frames line
    assert {k: v for k, v in stats.items() if k not in ("accepted", "lost") and v} == {"other_peer": sent}
    assert stats["accepted"] >= 1900  # the plant's states and heartbeats, as without the impostor
    assert any(e["kind"] == "other_peer" for e in events)
    assert not any(e["kind"] == "peer_changed" for e in events)
    # The GCS mirror is a separate endpoint: a HEARTBEAT a second and ATTITUDE per state, as before.
    # (It reads the mirror until it stops, at cycle 950, and 0.3 s more.)
    assert report["gcs"]["ATTITUDE"] >= 900 and report["gcs"]["HEARTBEAT"] >= 9
    # The impostor's packets never reached the node, so the frame replay leaves them out too.
    assert main(["replay", str(log), "--frames"]) == 0


@pytest.mark.timing
def test_lock_moves_to_a_new_address_only_after_the_peer_lost_time(sec52, tmp_path):
    from hil.log.reader import read_log

    ctrl_port, gcs_port = 14683, 14684
    log = tmp_path / "handover.mcap"
    ctrl = subprocess.Popen(
        [sys.executable, "-m", "hil", "control", str(sec52.path), "--bus", f"mavlink:udpin:127.0.0.1:{ctrl_port}",
         "--duration", "8", "--log", str(log), "--allow-skip"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    newcomer = Impostor(ctrl_port, gcs_port, rate=100.0, beats=5, wait=0.5)
    plant = subprocess.Popen(
        [sys.executable, "-m", "hil", "plant", str(sec52.path), "--bus", f"mavlink:udpout:127.0.0.1:{ctrl_port}",
         "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--duration", "30", "--no-log"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        newcomer.wait_started(30)
        time.sleep(1.0)  # refused while the plant talks
        plant.kill()
        killed = time.monotonic()
        out, err = ctrl.communicate(timeout=30)
    finally:
        plant.kill()
        ctrl.kill()
        report = newcomer.finish()
    assert report["started"] is not None and report["started"] < killed - 1.0, report
    assert report["received"], err
    first = report["received"][0]  # time.monotonic() of the newcomer's process: the node's clock too
    print(f"newcomer sent {report['sent']}, received {len(report['received'])}, "
          f"the first {first - killed:.3f} s after the kill")  # fmt: skip
    # Nothing while the plant was the peer, nor in the peer-lost time after it went silent (a
    # pause only makes the first later); then its HANDOVER_AFTER packets (10 ms apart), the
    # hand-over, and only after it the controller's next packet: in order, on one clock.
    assert first - killed >= PEER_LOST_AFTER
    events = read_log(log).events
    changed = [e for e in events if e["kind"] == "peer_changed"]
    assert len(changed) == 1 and f"{HANDOVER_AFTER} accepted packets" in changed[0]["message"], changed
    lost = next(e for e in events if e["kind"] == "peer_lost")
    assert lost["mono_time"] < changed[0]["mono_time"] <= first
    # Its packets before the hand-over were refused as other_peer, in the summary's frames line.
    frames_line = next(line for line in out.splitlines() if line.startswith("frames:"))
    n = int(frames_line.split("other_peer ")[1].split(",")[0].split(")")[0])
    print(frames_line)
    assert 200 <= n <= report["sent"]  # ~1 s at 100 Hz while the plant lived, ~3 s after


class SteppedClock:
    """A monotonic clock that moves 1 ms a reading, and jumps when told (no real waiting)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 0.001
        return self.t


def test_hand_over_rule_step_by_step():
    """The rule on one port, on a stepped clock: the first address whose packet passes is the
    peer; another one (same sysid) is refused as other_peer, or by its own reason when its
    packet would fail anyway; after the peer-lost time, HANDOVER_AFTER accepted packets in
    a row move the lock, and the old address is then the other one."""
    from hil.links.mavlink.codec import MavlinkCodec, MavlinkSettings
    from hil.links.mavlink.connections import Pipe
    from hil.links.mavlink.port import MavlinkPort
    from hil.values import PlantState

    port = 14685
    clock = SteppedClock()
    events: list[dict] = []
    pipe = Pipe(parse_endpoint(f"udpin:127.0.0.1:{port}"))
    mport = MavlinkPort(
        pipe, MavlinkCodec(MavlinkSettings(), "controller", 0.01), ("plant_state",), clock=clock,
        on_event=events.append,
    )  # fmt: skip
    a, b = _udp(), _udp()
    vehicle = MavlinkCodec(MavlinkSettings(), "plant", 0.01)
    k = 0

    def state(sock: socket.socket) -> None:
        nonlocal k
        sock.sendto(vehicle.encode(PlantState(0.1, 0.0, False), k)[0][1], ("127.0.0.1", port))
        k += 1

    def beat(sock: socket.socket) -> None:
        sock.sendto(vehicle.heartbeat()[0][1], ("127.0.0.1", port))

    def settle() -> list:
        time.sleep(0.02)  # the datagrams are in the socket
        got = []
        while (r := mport.receive(0.01)) is not None:
            got.append(r)
        return got

    def answered(sock: socket.socket) -> bool:
        """Whether what the port writes now goes to ``sock`` (its own heartbeats before drained)."""
        time.sleep(0.01)
        _drain(sock)
        assert pipe.write(b"answer")
        time.sleep(0.02)
        return bool(_drain(sock))

    try:
        state(a)
        assert len(settle()) == 1 and mport.peer_address == a.getsockname()
        beat(b)
        state(b)
        b.sendto(b"\xfd" + bytes(30), ("127.0.0.1", port))  # no packet: counted as what it is
        assert settle() == []
        assert mport.stats["other_peer"] == 2 and mport.stats["truncated"] + mport.stats["bad_crc"] == 1
        assert answered(a) and not answered(b)
        state(a)
        assert len(settle()) == 1  # the peer's stream is untouched by b's states
        # Silent for less than the peer-lost time: b still refused, however many it sends.
        clock.t += PEER_LOST_AFTER - 0.2
        for _ in range(2 * HANDOVER_AFTER):
            beat(b)
        assert settle() == [] and answered(a) and not answered(b)
        # Past it: HANDOVER_AFTER - 1 accepted packets are not enough ...
        clock.t += 0.5
        for _ in range(HANDOVER_AFTER - 1):
            beat(b)
        assert settle() == [] and mport.peer_address == a.getsockname()
        # ... a rejected one starts the count again, the next HANDOVER_AFTER move the lock.
        b.sendto(
            MavlinkCodec(MavlinkSettings(vehicle_sysid=2), "plant", 0.01).heartbeat()[0][1],
            ("127.0.0.1", port),
        )
        for _ in range(HANDOVER_AFTER - 1):
            beat(b)
        assert settle() == [] and mport.peer_address == a.getsockname()
        beat(b)
        settle()
        assert mport.peer_address == b.getsockname() and mport.peer_changes == 1
        assert answered(b) and not answered(a)
        state(b)
        assert len(settle()) == 1  # b's states are taken now
        state(a)
        assert settle() == []  # and a is the other address
        assert [e["kind"] for e in events].count("peer_changed") == 1
        assert mport.stats["other_system"] == 1
        assert mport.stats["other_peer"] == 2 + 2 * HANDOVER_AFTER + 2 * (HANDOVER_AFTER - 1) + 1 + 1
    finally:
        for s in (a, b):
            s.close()
        mport.close()


if __name__ == "__main__":
    impostor_main(
        int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
    )
