"""Bus faults without a kernel: the interface going down and up, bus-off, error frames.

``DownBus`` is a python-can bus on a fake clock that does what the socketcan bus did over
vcan0 in the QEMU guest (``ip link set vcan0 down`` / ``up``): a ``recv`` blocked when the
link goes down raises ``CanOperationError`` (errno ENETDOWN) once, then blocks as usual;
every ``send`` while down raises it at once; after ``up`` the same socket works again.
``tests/test_socketcan.py`` does the same on a real vcan0.
"""

from __future__ import annotations

import errno
import math
import time
from collections.abc import Callable
from typing import Any

import can
import pytest

from hil.errors import BusDown
from hil.exitcodes import BUS_DOWN, EPILOG
from hil.links.can.codec import Encoder
from hil.links.can.port import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CNT,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_RESTARTED,
    CanPort,
    decode_error_frame,
)
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.sim.plant import PlantSimulator
from hil.values import ActuatorCommand, FaultTruth, PlantState
from tests.fakes import FakeClock

TS = 0.01
ENETDOWN_RECV = "Error receiving: Network is down"


def trajectory(k: int) -> tuple[float, float]:
    t = k * TS
    return 0.5 * math.exp(-t), -0.5 * math.exp(-t)


class DownBus(can.BusABC):
    """A peer sending ``produce(k)`` at k*TS on a fake clock; down over [down_from, down_until)."""

    def __init__(
        self,
        clock: FakeClock,
        produce: Callable[[int], list[Any]],
        down_from: float = math.inf,
        down_until: float = math.inf,
    ):
        self.clock = clock
        self.produce = produce
        self.down_from, self.down_until = down_from, down_until
        self.encoder = Encoder()
        self.next_k = 0
        self.pending: list[can.Message] = []
        self.sent: list[tuple[float, can.Message]] = []
        self.failed_sends = 0
        self._error_pending = False  # the socket's ENETDOWN, reported once (as SocketCAN does)
        super().__init__(channel="down")

    def _down(self, t: float) -> bool:
        return self.down_from <= t < self.down_until

    def _step_to(self, t: float) -> None:
        """Advance the clock to ``t``, producing the peer's frames due meanwhile."""
        while self.next_k * TS <= t + 1e-12:
            k, self.next_k = self.next_k, self.next_k + 1
            for value in self.produce(k):
                frame = self.encoder.encode(value)  # a frame sent while down is lost: counter moves on
                if not self._down(k * TS):
                    self.pending.append(frame.to_message())
        if self.clock.t < self.down_from <= t:
            self._error_pending = True
        self.clock.t = max(self.clock.t, t)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        now = self.clock.t
        self._step_to(now)
        if self._error_pending:
            self._error_pending = False
            raise can.CanOperationError(ENETDOWN_RECV, errno.ENETDOWN)
        if not self.pending:
            end = now + (timeout or 0.0)
            t_next = self.next_k * TS
            if self.down_from > now:
                t_next = min(t_next, self.down_from)  # a blocked recv wakes with the link going down
            self._step_to(min(end, t_next))
            if self._error_pending:
                self._error_pending = False
                raise can.CanOperationError(ENETDOWN_RECV, errno.ENETDOWN)
        if not self.pending:
            return None
        msg = self.pending.pop(0)
        msg.timestamp = time.time()  # "just now": the port takes the fake clock's now
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._down(self.clock.t):
            self.failed_sends += 1
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        self.sent.append((self.clock.t, msg))


def plant_frames(k: int) -> list[Any]:
    return [FaultTruth(0.0, k), PlantState(*trajectory(k))]


def controller_on(sec52, bus: DownBus, clock: FakeClock, **opts: Any):
    events: list[dict[str, Any]] = []
    records: list[dict[str, Any]] = []
    port = CanPort(
        bus,
        accepts=("plant_state", "fault_truth"),
        clock=clock.now,
        sleep=lambda s: setattr(clock, "t", clock.t + s),
        on_event=events.append,
    )
    node = ControllerNode(
        sec52.build_controller(),
        port,
        ControllerOptions(ts=TS, **opts),
        clock=clock,
        on_cycle=records.append,
        on_event=events.append,
    )
    return node, port, records, events


def kinds(events: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [e for e in events if e["kind"] == kind]


def test_controller_goes_safe_within_3_cycles_of_the_bus_going_down_and_runs_again_after_it_is_back(sec52):
    clock = FakeClock()
    bus = DownBus(clock, plant_frames, down_from=1.0, down_until=1.5)
    node, port, records, events = controller_on(sec52, bus, clock, cycles=300, recover_cycles=5)
    node.run()
    by_time = [(r["deadline"], r["mode"]) for r in records]
    first_safe = next(t for t, m in by_time if m == "SAFE")
    assert 1.0 < first_safe <= 1.0 + 3 * TS
    assert all(m == "SAFE" for t, m in by_time if first_safe <= t < 1.5)
    assert all(r["u"] == 0.0 for r in records if r["mode"] == "SAFE")
    back = next(t for t, m in by_time if t > 1.5 and m == "RUN")
    # Back at 1.5 (this port checks no alive counters): recover_cycles = 5 fresh states,
    # 1.50..1.54, RUN in the cycle half a period after the 5th.
    assert back == pytest.approx(1.5 + 4 * TS + 0.5 * TS, abs=1e-6)
    assert node.mode == "STOPPED" and node.bus_down is None
    # Counted: one receive failure (the socket's ENETDOWN), then both frames of each of the
    # 50 cycles while down; said once each way.
    assert bus.failed_sends == 100
    assert port.bus_errors == 101 and port.bus_downs == 1
    (down,) = kinds(events, "bus_down")
    (up,) = kinds(events, "bus_up")
    assert down["time"] == pytest.approx(1.0)
    assert down["message"] == f"bus down: receive failed: {ENETDOWN_RECV} [Error Code 100]"
    assert up["time"] == pytest.approx(1.5)
    assert up["message"].startswith("bus up again after 0.500 s (receive failed:")
    assert port.down_for() == 0.0


def test_bus_down_for_good_ends_the_run_within_bus_down_timeout_naming_the_reason(sec52):
    clock = FakeClock()
    bus = DownBus(clock, plant_frames, down_from=1.0)
    node, port, records, events = controller_on(sec52, bus, clock, cycles=None, bus_down_timeout=0.5)
    node.run()  # returns: no exception, no hang
    assert node.bus_down == (
        f"down for 0.5 s (receive failed: {ENETDOWN_RECV} [Error Code 100]); "
        "the run ended with the safe command unsent"
    )
    assert 1.5 < records[-1]["deadline"] <= 1.5 + TS
    assert records[-1]["mode"] == "SAFE" and node.mode == "STOPPED"
    (limit,) = kinds(events, "bus_down_timeout")
    assert limit["message"].startswith("bus down for 0.5 s") and limit["message"].endswith("the run ends")
    assert port.bus_downs == 1 and not kinds(events, "bus_up")


def test_lockstep_peer_timeout_does_not_end_a_run_whose_bus_is_down_only_the_bus_down_limit_does(sec52):
    clock = FakeClock()
    bus = DownBus(clock, plant_frames, down_from=1.0, down_until=2.0)  # 1 s: twice the peer timeout
    node, port, records, _ = controller_on(sec52, bus, clock, cycles=250, lockstep=True, peer_timeout=0.5)
    node.run()
    assert len(records) == 250 and node.bus_down is None
    assert port.bus_downs == 1 and port.down_for() == 0.0

    clock = FakeClock()
    bus = DownBus(clock, plant_frames, down_from=1.0)
    node, _, _, _ = controller_on(
        sec52, bus, clock, cycles=250, lockstep=True, peer_timeout=0.5, bus_down_timeout=2.0
    )
    node.run()  # not PeerLost at 1.5 s
    assert node.bus_down is not None and node.bus_down.startswith("down for 2.0 s (receive failed:")
    assert 3.0 < clock.t <= 3.0 + 0.1 + 1e-9  # waits in steps of 0.1 s


def commands(k: int) -> list[Any]:
    return [ActuatorCommand(1.5, 0, k)]


def plant_on(sec52, bus: DownBus, clock: FakeClock, **opts: Any) -> PlantNode:
    port = CanPort(
        bus, accepts=("actuator_command",), clock=clock.now, sleep=lambda s: setattr(clock, "t", clock.t + s)
    )
    plant = PlantSimulator(sec52.model, sec52.fault, sec52.x0, TS)
    return PlantNode(plant, port, PlantOptions(ts=TS, **opts), clock=clock)


def test_plant_applies_its_safe_command_while_the_bus_is_down_and_the_commands_again_after(sec52):
    clock = FakeClock()
    bus = DownBus(clock, commands, down_from=1.0, down_until=1.5)
    node = plant_on(sec52, bus, clock, steps=300)
    node.run()
    applied = list(node.applied)  # applied[i]: the u chosen at t = (i + 1) Ts
    # The last command before the gap came at 0.99 s: held while younger than
    # command_timeout = 3 Ts (1.02 s is that age, give or take float), then the safe command
    # until the first command after the gap, at 1.50 s.
    assert applied[:101] == [1.5] * 101
    assert applied[102:149] == [0.0] * 47
    assert applied[149:] == [1.5] * 151
    assert node.port.bus_downs == 1 and node.port.down_for() == 0.0
    assert bus.failed_sends == 2 * 50  # FaultTruth + PlantState of each step while down, dropped


def test_plant_on_a_bus_down_for_good_ends_with_bus_down_after_its_timeout(sec52):
    clock = FakeClock()
    bus = DownBus(clock, commands, down_from=1.0)
    node = plant_on(sec52, bus, clock, steps=1000, bus_down_timeout=0.5)
    with pytest.raises(BusDown, match=r"^plant: bus down for 0\.5 s \(receive failed: Error receiving"):
        node.run()
    assert 1.5 < clock.t <= 1.5 + TS + 1e-9
    assert all(u == 0.0 for u in list(node.applied)[104:])


# ------------------------------------------------------------------ error frames


def error_frame(cls: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False, data=data)


def test_error_frames_decode_by_linux_can_error_h():
    assert decode_error_frame(error_frame(CAN_ERR_BUSOFF)) == ("bus_off", "error frame 0x040: bus-off")
    passive = error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 3]))
    assert decode_error_frame(passive) == (
        "error_passive",
        "error frame 0x204: controller problem (tx passive); tx errors 128, rx errors 3",
    )
    assert decode_error_frame(error_frame(CAN_ERR_RESTARTED)) == (
        "restarted",
        "error frame 0x100: controller restarted",
    )
    assert decode_error_frame(error_frame(0x20 | 0x80)) == (
        "error_frame",
        "error frame 0x0A0: no ack; bus error",
    )
    warning = error_frame(CAN_ERR_CRTL, bytes([0, 0x08, 0, 0, 0, 0, 0, 0]))
    assert decode_error_frame(warning) == (
        "error_frame",
        "error frame 0x004: controller problem (tx warning)",
    )


def test_error_frames_on_the_bus_are_counted_per_kind_and_their_events_rate_limited():
    """Crafted error frames on python-can's virtual bus (vcan makes none of its own)."""
    sender = can.Bus(interface="virtual", channel="bus-faults-errors")
    receiver = can.Bus(interface="virtual", channel="bus-faults-errors")
    events: list[dict[str, Any]] = []
    frames: list[dict[str, Any]] = []
    t = [0.0]
    # kernel_filter=False: python-can filters in software on the virtual bus, and its id
    # filters drop error frames (on SocketCAN the kernel passes them by their own error mask).
    port = CanPort(
        receiver,
        accepts=("plant_state",),
        clock=lambda: t[0],
        on_event=events.append,
        on_frame=frames.append,
        kernel_filter=False,
    )
    try:
        for i in range(100):  # 100 bus errors within 0.5 s: one event, all counted
            t[0] = i * 0.005
            sender.send(error_frame(0x80))
            assert port.receive(0.0) is None or pytest.fail("an error frame is not a value")
        t[0] = 1.0
        sender.send(error_frame(0x80))
        assert port.receive(0.0) is None
        sender.send(error_frame(CAN_ERR_BUSOFF))
        port.receive(0.0)
        assert port.down_for() == 0.0  # the same clock instant
        assert port.down_reason == "error frame 0x040: bus-off"
        t[0] = 1.2
        assert port.down_for() == pytest.approx(0.2)
        sender.send(Encoder().encode(PlantState(0.1, 0.2)).to_message())  # a frame: up again
        port.receive(0.0)
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert port.error_frames == {"bus_off": 1, "error_passive": 0, "restarted": 0, "error_frame": 101}
    shown = [(e["kind"], e["message"]) for e in events if e["kind"] != "e2e_sync"]
    assert shown == [
        ("error_frame", "error frame 0x080: bus error"),
        ("error_frame", "error frame 0x080: bus error (+99 more since the last)"),
        ("bus_off", "error frame 0x040: bus-off"),
        ("bus_down", "bus down: error frame 0x040: bus-off"),
        ("bus_up", "bus up again after 0.200 s (error frame 0x040: bus-off)"),
    ]
    assert port.bus_errors == 0 and port.bus_downs == 1  # no send or receive failed
    assert sum(1 for f in frames if f.get("reject") == "error_frame") == 102


def test_bus_down_has_its_own_documented_exit_code():
    assert BUS_DOWN == 4
    assert "4 the bus went down and stayed down longer than [hil] bus_down_timeout" in EPILOG
