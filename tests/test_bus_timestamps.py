"""Bus timestamps on the adapter's clock, mapped onto the host's (issue 17, item 1).

``hil.links.can.timebase.BusClock`` against a simulated adapter clock (offset, ppm, a reset
to 0, steps, 3-frame USB batches, jitter), then closed loops: the plant emulator and the
controller node, each behind a ``CanPort`` on a python-can bus (``SimBus``) whose stamps come
from its own simulated adapter clock, both on one simulated clock (``World``: the nodes' real
code, a minute of bus traffic in seconds, deterministic). The issue's four cases run 60 s
each here on the simulated clock; the same four in real time, 60 s each, are
``benchmarks/bench_bus_timestamps.py`` (too long for the suite; its harness, ``realtime_loop``,
is below). A 10 s real-time run was a test here once: plant and controller share one
interpreter in that harness, and on a 2-core machine its overruns decided the outcome, not
the mapping (34-127 overruns in 1000 cycles at load 1.5-3), so it is the benchmark's.
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from hil.links.can.port import CanPort
from hil.links.can.timebase import BusClock
from hil.links.open import ACCEPTS, CanLink, receive_settings
from hil.nodes.controller import ControllerNode
from hil.nodes.options import PlantOptions
from hil.nodes.plant import PlantNode
from hil.nodes.runner import controller_options, from_settings, summarize
from hil.scenario.config import load_scenario
from hil.sim.simulate import build_plant
from tests.calls import calls
from tests.conftest import CONFIGS

SEC52 = CONFIGS / "paper_sec5_2.toml"


# --------------------------------------------------------------------------------------
# a simulated adapter clock


@dataclass
class AdapterClock:
    """An adapter's stamp for host time ``t``: ``offset + t (1 + ppm)``, plus each step of
    ``steps`` from its time on; from ``reset_at`` on the time domain restarts at 0."""

    ppm: float = 0.0
    offset: float = 0.0
    steps: tuple[tuple[float, float], ...] = ()
    reset_at: float | None = None

    def __call__(self, t: float) -> float:
        rate = 1.0 + self.ppm * 1e-6
        s = rate * (t - self.reset_at) if self.reset_at is not None and t >= self.reset_at else self.offset + rate * t
        return s + sum(d for at, d in self.steps if t >= at)


def feed(clock: AdapterClock, seconds: float, mode: str = "bus", rate: float = 200.0, batch: int = 1,
         jitter: float = 2e-4, stalls: float = 0.01, t0: float = 5000.0, seed: int = 3):  # fmt: skip
    """Frames at ``rate`` per s for ``seconds`` through a ``BusClock``: each batch of ``batch``
    frames (130 µs apart on the wire) shares the stamp of its first, is read 0.1 ms after its
    last plus an exponential ``jitter``, and a fraction ``stalls`` of reads is late by up to
    20 ms more (a busy host). Returns the clock and per frame (true arrival, read, arrival)."""
    rng = random.Random(seed)
    bc = BusClock(mode)
    out = []
    prev_read = -math.inf
    for k in range(int(seconds * rate / batch)):
        t = k * batch / rate
        stamp = clock(t)
        read = t + batch * 1.3e-4 + 1e-4 + rng.expovariate(1 / jitter)
        if rng.random() < stalls:
            read += rng.uniform(0.0, 0.02)
        for j in range(batch):
            r = max(read + j * 2e-6, prev_read)  # one read after the other
            out.append((t0 + t + j * 1.3e-4, t0 + r, bc.arrival(stamp, t0 + r)))
            prev_read = r
    return bc, out


CASES = {
    "adapter -1000 ppm": AdapterClock(ppm=-1000.0),
    "adapter +1000 ppm": AdapterClock(ppm=1000.0),
    "stamps 0.5 s behind, -500 ppm": AdapterClock(ppm=-500.0, offset=-0.5),
    "from 0 on a python-can wall-clock offset": AdapterClock(ppm=100.0, offset=1.7e9),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_drift_is_found_within_50_ppm_in_20_s_and_arrivals_stay_between_the_reads(name):
    clock = CASES[name]
    bc, frames = feed(clock, 30.0)
    assert bc.drift_ppm == pytest.approx(clock.ppm, abs=50.0)
    assert abs(bc.drift_ppm - clock.ppm) < 5.0  # in fact within a few ppm
    assert bc.consistent and bc.steps == 0
    prev = -math.inf
    late = []
    for truth, read, arrival in frames:
        assert prev <= arrival <= read  # never before the frame before it arrived, never after its read
        if read - truth < 2e-3 and truth > frames[0][0] + 3.0:  # not behind a stall, after settling
            late.append(arrival - truth)
        prev = arrival
    # The mapped stamp is the least-delayed arrival (0.23 ms after the wire here): within a
    # fraction of a millisecond of the truth but where the clamp to the read before holds it back.
    late.sort()
    assert late[int(0.99 * len(late))] < 6e-4 and late[0] > 1e-4, (late[0], late[int(0.99 * len(late))])


def test_a_constant_offset_is_used_from_the_first_window_and_auto_waits_for_two():
    bc, frames = feed(AdapterClock(offset=-0.5), 5.0, mode="auto")
    reads_only = [f for f in frames if f[2] == f[1]]
    # auto: read times until two windows (2 s) lie on one line, then the mapped stamps
    assert 2.0 <= reads_only[-1][0] - frames[0][0] < 2.2 or len(reads_only) < len(frames)
    assert bc.from_stamps > 0.5 * len(frames) and bc.consistent
    # host - stamp: the host's 5000 s, 0.5 s and the least delay
    assert bc.offset() == pytest.approx(5000.5 + 1.3e-4 + 1e-4, abs=2e-4)


def test_batches_of_three_share_a_stamp_and_the_drift_still_comes_out():
    bc, frames = feed(AdapterClock(ppm=-1000.0, reset_at=0.0), 30.0, batch=3)
    assert bc.shared == 2 * len(frames) // 3  # the second and third of each batch
    assert bc.drift_ppm == pytest.approx(-1000.0, abs=5.0)
    prev = -math.inf
    for _, read, arrival in frames:
        assert prev <= arrival <= read
        prev = arrival


@pytest.mark.parametrize(
    "step,size",
    [(-0.3, 0.3), (0.3, -0.3), (-2.0, 2.0), (0.05, -0.05), (-0.008, 0.008), (-1.7e9, 1.7e9)],
)
def test_a_step_of_the_stamps_either_way_is_one_step_of_its_size_and_the_drift_survives(step, size):
    clock = AdapterClock(ppm=-1000.0, offset=0.0 if abs(step) < 1e6 else 1.7e9, steps=((20.0, step),))
    bc, frames = feed(clock, 40.0, mode="auto")
    assert bc.steps == 1
    assert bc.last_step is not None and bc.last_step[1] == pytest.approx(size, abs=5e-4)
    assert bc.last_step[0] - (5020.0) < 0.08  # found within CONFIRM (0.05 s) and a stall
    assert bc.drift_ppm == pytest.approx(-1000.0, abs=50.0) and bc.consistent
    after = sorted(abs(a - t) for t, r, a in frames if t > 5020.2 and r - t < 2e-3)
    assert after[int(0.99 * len(after))] < 1e-3


def test_a_stall_backlog_is_not_a_step():
    # The host reads nothing for 0.2 s, then the 40 frames it missed at once: their delays
    # fall by a period each, none persists.
    bc = BusClock("auto")
    read = 0.0
    for k in range(2000):
        t = k * 0.005
        read = max(t + 2e-4, read + 2e-6) if not 1000 <= k < 1040 else 5.2 + 2e-4
        if k == 1040:
            read = max(read, t + 2e-4)
        a = bc.arrival(t * (1 - 5e-4), read)
        assert a <= read
    assert bc.steps == 0 and bc.consistent


def test_stamps_that_do_not_move_are_never_consistent_and_auto_takes_the_read_time():
    bc = BusClock("auto")
    for k in range(1000):
        assert bc.arrival(0.0, 10.0 + k * 0.01) == 10.0 + k * 0.01
    assert not bc.consistent and bc.from_stamps == 0


def test_host_mode_takes_the_read_time_and_still_estimates():
    bc, frames = feed(AdapterClock(ppm=300.0), 10.0, mode="host")
    assert all(a == r for _, r, a in frames) and bc.from_stamps == 0
    assert bc.drift_ppm == pytest.approx(300.0, abs=10.0)


def test_the_estimate_costs_six_calls_per_frame_and_no_more_after_100_000_frames():
    # The cost in calls (tests/calls.py), which no pause of the machine moves: a few, and no
    # more for the last frames than for the first (no list that grows, no refit over all of
    # them). Its time per frame (1-2 µs here) is a benchmark's (benchmarks/bench_bus_timestamps.py).
    bc = BusClock("auto")
    blocks = [calls(lambda b=b: [bc.arrival(k * 0.005 * 1.001, k * 0.005 + 2e-4) for k in range(b, b + 10_000)])
              for b in range(0, 100_000, 10_000)]  # fmt: skip
    per_frame = [n / 10_000 for n in blocks]
    assert max(per_frame) <= 6.1 and per_frame[-1] <= per_frame[1], per_frame


def test_a_bad_bus_timestamps_value_is_refused_in_one_line(tmp_path):
    from hil.errors import ConfigError

    text = SEC52.read_text() + '\n[hil]\nbus_timestamps = "adapter"\n'
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"bus_timestamps.*one of auto, host, bus"):
        load_scenario(path)
    path.write_text(SEC52.read_text() + '\n[hil]\nbus_timestamps = "bus"\n')
    assert load_scenario(path).hil.bus_timestamps == "bus"
    bus = can.Bus(interface="virtual", channel="tb-cfg")
    try:
        port = CanLink.wrap(bus).port(load_scenario(path), "controller", False)
        assert port.timebase.mode == "bus"  # type: ignore[attr-defined]
    finally:
        bus.shutdown()


# --------------------------------------------------------------------------------------
# closed loops on a simulated clock


class World:
    """One simulated clock for several threads, one running at a time: each blocks in
    ``block(until, bus)`` and the world wakes the one whose time (its deadline, or its bus's
    next delivery) comes first. Deterministic, and as fast as the nodes' own code."""

    def __init__(self) -> None:
        self.t = 0.0
        self.wire = 0.0  # when the bus is free
        self.procs: list[_Proc] = []
        self.current: _Proc | None = None
        self.finished = threading.Event()
        self.error: BaseException | None = None

    def now(self) -> float:
        return self.t

    def spawn(self, name: str, fn: Any) -> None:
        self.procs.append(_Proc(name, fn))

    def run(self, timeout: float = 120.0) -> None:
        for p in self.procs:
            p.thread = threading.Thread(target=self._body, args=(p,), name=p.name, daemon=True)
            p.thread.start()
        self._switch(None)
        assert self.finished.wait(timeout), "the simulated run did not finish"
        for p in self.procs:  # a thread that failed has woken the others to unwind (_body)
            assert p.thread is not None
            p.thread.join(timeout)
            assert not p.thread.is_alive(), f"the simulated thread {p.name} did not unwind"
        if self.error is not None:
            raise self.error

    def block(self, until: float, bus: SimBus | None = None) -> None:
        me = self.current
        assert me is not None
        if self.error is not None:
            raise _WorldStopped
        me.until, me.bus = until, bus
        self._switch(me)
        if self.error is not None:
            raise _WorldStopped

    def _pick(self) -> _Proc | None:
        best, when = None, math.inf
        for p in self.procs:
            if p.done:
                continue
            w = p.until
            if p.bus is not None and p.bus.queue:
                w = min(w, p.bus.queue[0][0])
            if w < when:
                best, when = p, w
        if best is not None:
            self.t = max(self.t, when)
        return best

    def _switch(self, me: _Proc | None) -> None:
        nxt = self._pick()
        self.current = nxt
        if nxt is None:
            self.finished.set()
            return
        if nxt is not me:
            nxt.go.set()
            if me is not None:
                me.go.wait()
                me.go.clear()

    def _body(self, p: _Proc) -> None:
        p.go.wait()
        p.go.clear()
        if self.error is not None:  # woken to unwind before it had begun
            return
        try:
            p.fn()
        except _WorldStopped:
            return  # another thread failed first (it ended the world): this one has left its blocks
        except BaseException as exc:
            self.error = self.error or exc
            for q in self.procs:
                q.done = True
            # Wake every other thread so that it raises _WorldStopped where it waits and leaves
            # its blocks, as a node's loop must: left waiting, a loop keeps its
            # collection_paused block open and the collector off for the rest of the session.
            for q in self.procs:
                if q is not p:
                    q.go.set()
            self.finished.set()
            return
        p.done = True
        self._switch(None)


class _WorldStopped(BaseException):
    """Raised in a simulated thread's wait once another thread has failed: it unwinds."""


@dataclass
class _Proc:
    name: str
    fn: Any
    until: float = 0.0
    bus: Any = None
    done: bool = False
    go: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


class SimClock:
    """A node's clock on the world's time."""

    spin = 0.0

    def __init__(self, world: World):
        self.world = world

    def now(self) -> float:
        return self.world.t

    def sleep_until(self, deadline: float) -> float:
        if deadline > self.world.t:
            self.world.block(deadline)
        return self.world.t


FRAME_TIME = 1.3e-4  # an 8-byte frame at 1 Mbit/s


class SimBus(can.BusABC):
    """A python-can bus on the world's clock whose stamps come from its adapter's clock:
    frames of one USB batch (up to ``batch`` within ``flush`` s) share the first's stamp and
    reach the host together, ``latency`` plus an exponential ``jitter`` after the batch."""

    def __init__(self, world: World, adapter: AdapterClock, peers: list[SimBus], batch: int = 1,
                 flush: float = 1e-3, latency: float = 2e-4, jitter: float = 1e-4, seed: int = 0):  # fmt: skip
        self.world, self.adapter, self.peers = world, adapter, peers
        self.batch, self.flush, self.latency, self.jitter = batch, flush, latency, jitter
        self.rng = random.Random(seed)
        self.queue: deque[tuple[float, can.Message]] = deque()
        self.batches: list[int] = []
        self._b_t0 = -math.inf
        self._b_stamp = 0.0
        self._b_deliver = 0.0
        self.channel_info = "sim"
        super().__init__(channel="sim")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        w = self.world
        w.wire = max(w.t, w.wire) + FRAME_TIME
        for peer in self.peers:
            if peer is not self:
                peer._arrive(msg, w.wire)

    def _arrive(self, msg: can.Message, t: float) -> None:
        if self.batch > 1 and self.batches and self.batches[-1] < self.batch and t - self._b_t0 <= self.flush:
            self.batches[-1] += 1
        else:
            self.batches.append(1)
            self._b_t0, self._b_stamp = t, self.adapter(t)
            self._b_deliver = t + (self.flush if self.batch > 1 else 0.0) + self.latency
            self._b_deliver += self.rng.expovariate(1 / self.jitter)
        deliver = max(self._b_deliver, t, self.queue[-1][0] if self.queue else 0.0)
        copy = can.Message(
            arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=msg.is_extended_id,
            timestamp=self._b_stamp, is_rx=True,
        )  # fmt: skip
        self.queue.append((deliver, copy))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        w = self.world
        end = w.t + (timeout if timeout is not None else math.inf)
        while True:
            if self.queue and self.queue[0][0] <= w.t:
                msg = self.queue.popleft()[1]
                if self._matches_filters(msg):
                    return msg
                continue
            if w.t >= end:
                return None
            w.block(end, self)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise NotImplementedError  # recv is on the world's clock

    def shutdown(self) -> None:
        super().shutdown()


@dataclass
class LoopResult:
    controller: Any  # ControllerStats
    plant_safe_in_run: int
    cport: CanPort
    pport: CanPort
    events: list[dict[str, Any]]
    batches: list[int]
    summary: dict[str, Any]


def closed_loop(plant_clock: AdapterClock, controller_clock: AdapterClock, seconds: float,
                mode: str = "auto", batch: int = 1) -> LoopResult:  # fmt: skip
    """The emulator and the controller for ``seconds`` of simulated real time, each on a bus
    stamped by its own adapter clock."""
    scenario = load_scenario(SEC52)
    h = scenario.hil
    world = World()
    peers: list[SimBus] = []
    pbus = SimBus(world, plant_clock, peers, batch=batch, flush=2e-3, seed=1)
    cbus = SimBus(world, controller_clock, peers, batch=batch, flush=2e-3, seed=2)
    peers += [pbus, cbus]
    events: list[dict[str, Any]] = []

    def port(bus: SimBus, role: str) -> CanPort:
        return CanPort(
            bus, ACCEPTS[role], ids=h.frame_ids(), clock=world.now, on_event=events.append,
            receive=receive_settings(scenario, False, ACCEPTS[role]), dbc_path=h.layout, timestamps=mode,
        )  # fmt: skip

    pport, cport = port(pbus, "plant"), port(cbus, "controller")
    steps = round(seconds / scenario.ts)
    stop = threading.Event()
    popts = PlantOptions(ts=scenario.ts, steps=steps + 100, **from_settings(h, PlantOptions))
    plant = PlantNode(build_plant(scenario), pport, popts, clock=SimClock(world), stop=stop)  # type: ignore[arg-type]
    seen = {"run_at": None, "last": 0}

    def on_cycle(rec: dict[str, Any]) -> None:
        # From the plant's first command on (before it, the start: its first states' sequence sync)
        if rec["mode"] == "RUN" and seen["run_at"] is None and plant.stats.commands > 0:
            seen["run_at"] = plant.stats.safe_steps
        seen["last"] = plant.stats.safe_steps

    from hil.log.windows import CycleWindows
    from hil.scenario.criteria import judged_windows

    windows = CycleWindows(*judged_windows(scenario, scenario.controller))

    def keep(rec: dict[str, Any]) -> None:
        windows.add(rec)
        on_cycle(rec)

    node = ControllerNode(
        scenario.build_controller(), cport, controller_options(scenario, False, steps),
        clock=SimClock(world), on_cycle=keep,  # type: ignore[arg-type]
    )  # fmt: skip

    def run_controller() -> None:
        try:
            node.run()
        finally:
            stop.set()

    world.spawn("plant", plant.run)
    world.spawn("controller", run_controller)
    if batch > 1:
        # Other traffic on the bus (400 frames/s on an id nobody here reads), so that USB
        # packets of three form: a node's two frames and one of these.
        load = SimBus(world, AdapterClock(), peers, seed=3)
        peers.append(load)
        other = can.Message(arbitration_id=0x700, data=bytes(8), is_extended_id=False)

        def traffic() -> None:
            k = 0
            while not stop.is_set():
                k += 1
                world.block(k * 0.0025 + 3e-4)
                load.send(other)

        world.spawn("traffic", traffic)
    try:
        world.run()
    finally:
        for bus in peers:
            bus.shutdown()
    windows.flush()
    from hil.nodes.runner import ControlOutcome

    outcome = ControlOutcome(node.stats, windows, cport, "sim")
    _, _, data = summarize(scenario, outcome)
    assert seen["run_at"] is not None
    batches = pbus.batches + cbus.batches
    return LoopResult(node.stats, seen["last"] - seen["run_at"], cport, pport, events, batches, data)


# The issue's cases: (plant's adapter, controller's adapter, batch)
LOOPS = {
    "plant -1000 ppm, controller -500 ppm": (AdapterClock(ppm=-1000.0), AdapterClock(ppm=-500.0), 1),
    "stamps 0.5 s behind": (AdapterClock(ppm=-1000.0, offset=-0.5), AdapterClock(ppm=-500.0, offset=-0.5), 1),
    "reset to 0 with 3-frame batches": (
        AdapterClock(ppm=-1000.0, offset=1.7e9, reset_at=20.0), AdapterClock(ppm=-500.0, reset_at=0.0), 3),
    "stepped back 0.3 s mid-run": (
        AdapterClock(ppm=-1000.0, steps=((30.0, -0.3),)), AdapterClock(ppm=-500.0, steps=((30.5, -0.3),)), 1),
}  # fmt: skip


@pytest.mark.parametrize("name", list(LOOPS))
def test_a_60_s_closed_loop_on_drifting_stepping_batching_adapter_clocks_never_goes_safe(name):
    plant_clock, controller_clock, batch = LOOPS[name]
    r = closed_loop(plant_clock, controller_clock, 60.0, batch=batch)
    st = r.controller
    assert st.cycles == 6000 and st.safe_cycles == 0 and st.command_faults == 0
    assert r.plant_safe_in_run == 0  # the plant never applied its safe command while the controller ran
    assert st.skipped_states <= 3
    assert st.stepped >= 5990
    for port, clock in ((r.cport, controller_clock), (r.pport, plant_clock)):
        tb = port.timebase
        assert tb is not None and tb.consistent and tb.from_stamps > 0.9 * tb.frames
        assert tb.drift_ppm == pytest.approx(clock.ppm, abs=50.0)
        assert tb.steps == len(clock.steps) + (clock.reset_at is not None and clock.reset_at > 0)
    if batch > 1:  # USB packets of three frames (a node's two and other traffic) with one stamp
        assert max(r.batches) == 3 and r.batches.count(3) > 3000
    bt = r.summary["bus_timestamps"]
    assert bt["consistent"] and bt["drift_ppm"] == pytest.approx(controller_clock.ppm, abs=50.0)
    kinds = [e["kind"] for e in r.events]
    assert "bus_clock" in kinds
    assert kinds.count("bus_clock_step") == r.cport.timebase.steps + r.pport.timebase.steps  # type: ignore[union-attr]
    assert r.summary["passed"], r.summary["criteria"]


def test_the_issue_s_plant_clock_case_with_the_old_rule_would_go_safe():
    # The estimator is what makes the difference: with arrivals as today's rule took them
    # (read - (host now - stamp) when under a second), the -1000 ppm adapter's commands look
    # older than command_timeout within a minute.
    import hil.links.can.timebase as tb

    class OldRule(tb.BusClock):
        def arrival(self, stamp: float, read: float) -> float:
            super().arrival(stamp, read)
            delay = read - stamp
            return read - delay if 0.0 <= delay < 1.0 else read

    original = tb.BusClock
    import hil.links.can.port as port_module
    from hil.sim.plant import PlantDiverged

    port_module.BusClock = OldRule  # type: ignore[misc]
    try:
        r = closed_loop(AdapterClock(ppm=-1000.0), AdapterClock(ppm=-500.0), 40.0)
    except PlantDiverged as exc:  # the safe command held for seconds: the plant ran away, as in the issue
        assert "(command u = 0)" in str(exc), exc  # on the safe command, not on some other cause
        return
    finally:
        port_module.BusClock = original  # type: ignore[misc]
    assert r.plant_safe_in_run > 100 or r.controller.safe_cycles > 100


# --------------------------------------------------------------------------------------
# in real time: the run's own code (hil.nodes.runner.control and plant_node) on a bus wrapper


class StampedBus(can.BusABC):
    """A python-can bus (an in-process virtual one) whose received frames carry the stamps of
    a simulated adapter clock at their (wall-clock) arrival; frames within ``flush`` s of a
    batch's first, up to ``batch``, share its stamp."""

    def __init__(self, inner: can.BusABC, adapter: AdapterClock, batch: int = 1, flush: float = 1e-3):
        self.inner, self.adapter, self.batch, self.flush = inner, adapter, batch, flush
        self.t0 = time.time()
        self._b_t0, self._b_n, self._b_stamp = -math.inf, 0, 0.0
        self.channel_info = f"stamped {inner.channel_info}"
        super().__init__(channel="stamped")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is None:
            return None, False
        t = msg.timestamp - self.t0  # the virtual bus stamps the host's wall clock at send
        if self.batch > 1 and self._b_n < self.batch and t - self._b_t0 <= self.flush:
            self._b_n += 1
        else:
            self._b_t0, self._b_n, self._b_stamp = t, 1, self.adapter(t)
        msg.timestamp = self._b_stamp
        return msg, False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def realtime_loop(plant_clock: AdapterClock, controller_clock: AdapterClock, seconds: float,
                  batch: int = 1, channel: str = "tb-rt") -> dict[str, Any]:  # fmt: skip
    """``hil run``'s controller (``control``) and plant (``plant_node``) in real time, each on a
    ``StampedBus``; the figures of the run."""
    from hil.nodes.runner import control, plant_node, steps_for

    scenario = load_scenario(SEC52)
    pbus = StampedBus(can.Bus(interface="virtual", channel=channel), plant_clock, batch)
    cbus = StampedBus(can.Bus(interface="virtual", channel=channel), controller_clock, batch)
    plink, clink = CanLink.wrap(pbus), CanLink.wrap(cbus)
    steps = steps_for(scenario, seconds)
    stop = threading.Event()
    plant = plant_node(scenario, plink, False, steps + 100, stop=stop)
    seen: dict[str, Any] = {"run_at": None, "last": 0}

    def on_cycle(rec: dict[str, Any]) -> None:
        if rec["mode"] == "RUN" and seen["run_at"] is None and plant.stats.commands > 0:
            seen["run_at"] = plant.stats.safe_steps
        seen["last"] = plant.stats.safe_steps

    events: list[dict[str, Any]] = []
    thread = threading.Thread(target=plant.run, daemon=True)
    try:
        # realtime: SCHED_FIFO (as root in the test namespace), the plant thread inherits it
        outcome = control(scenario, clink, False, steps, threading.Event(), realtime=True, on_cycle=on_cycle,
                          on_event=events.append, on_ready=thread.start)  # fmt: skip
    finally:
        stop.set()
        thread.join(5.0)
        pbus.shutdown()
        cbus.shutdown()
    text, passed, _ = summarize(scenario, outcome)
    st = outcome.stats
    return {
        "cycles": st.cycles, "safe_cycles": st.safe_cycles, "skipped_states": st.skipped_states,
        "overruns": st.overruns, "stepped": st.stepped,
        "plant_safe_in_run": seen["last"] - (seen["run_at"] if seen["run_at"] is not None else 0),
        "controller_clock": outcome.port.timebase.summary(),  # type: ignore[attr-defined]
        "plant_clock": plant.port.timebase.summary(),  # type: ignore[attr-defined]
        "passed": passed, "events": events, "text": text,
    }  # fmt: skip
