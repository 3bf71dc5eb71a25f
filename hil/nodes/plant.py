"""The plant emulator node: integrates the plant and its fault, publishes state every Ts.

At sample k it publishes ``FaultTruth(k)`` then ``PlantState(k)``. In real time the interval
[t_k, t_k+1) is decided at its deadline t_k+1: the newest valid ``ActuatorCommand`` whose
*arrival* (the port's receive stamp, not when it was read) is at or before that deadline is
held over it (zero-order hold) and integrated; one that arrived later counts for the next
interval. Before each decision the port is drained, late or not, so a plant that wakes late
still uses the commands that were waiting for it (``PlantStats.late_steps``,
``queued_taken``). A command older than ``command_timeout`` (default 3 Ts) at the deadline,
or none, gets the safe command, said in the next state frame's safe flag; a command that
carries the safe flag also gets the plant's own safe command, whatever its u.

The start (real time, ``plant_start``): "wait" holds the plant at x0, publishing it every Ts
with the scenario clock at 0, until a valid command arrives (the controller answers; its
receiver has synchronised), at most ``start_timeout`` (``ControllerAbsent``); the state it
answers is t = 0. "immediate" integrates from the first period whoever answers.

Lockstep (for CI): after publishing state k it waits for the command that answers it
(``AckAlive`` = the state's alive counter) before integrating to k+1. A lost frame is
recovered by re-sending the same state frame, same counter, every ``resend_interval``,
(the first state goes out twice at once: its copy confirms the new sequence, see ``hil.links.checks.e2e``),
at most ``max_resends`` times (waiting ``start_timeout`` for the very first answer);
then the run ends with ``PeerLost``, never a hang.

Every decided step goes to ``on_step`` (``hil.nodes.plantrun``: the plant's log and its
criteria) one step late, once the ``ControllerStatus`` that followed its command (the
controller's fault estimate at that state) has had time to come.

Bus faults: a state the port cannot send is dropped; without commands the watchdog applies
the safe command meanwhile. A bus with nothing sent or received for ``bus_down_timeout``
(None: no limit) ends the run with ``BusDown``; the re-send budget of lockstep only counts
while the bus is up.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hil.errors import BusDown
from hil.links.base import Port, Received, Sent
from hil.log.stats import Distribution
from hil.nodes.clock import MonotonicClock, collection_paused
from hil.nodes.controller import PeerLost
from hil.nodes.options import PlantOptions
from hil.sim.plant import PlantSimulator
from hil.sim.realism import RealisticPlant
from hil.values import ActuatorCommand, FaultTruth, PlantState

APPLIED_KEPT = 10_000  # commands ``PlantNode.applied`` remembers
StepHook = Callable[[dict[str, Any]], None]
BusyHook = Callable[..., None]  # on_busy(busy, until=None): as the controller's (hil.idle)


class ControllerAbsent(PeerLost):
    """Real time, ``plant_start = "wait"``: no controller answered within ``start_timeout``."""


@dataclass
class PlantStats:
    steps: int = 0
    safe_steps: int = 0
    resends: int = 0
    commands: int = 0  # valid commands received
    statuses: int = 0  # valid ControllerStatus frames received
    # The start (real time, plant_start = "wait"): states published at t = 0 and the time
    # held there before the first answer; safe steps before the first fresh command.
    start_states: int = 0
    waited: float = 0.0
    start_safe_steps: int = 0
    # Real time, a late wake: steps decided more than half a period after their deadline, and
    # commands read after the deadline they drove (waiting in the port's queue).
    late_steps: int = 0
    queued_taken: int = 0
    # Real time: fresh steps driven by an earlier answer, the answer to their own state having
    # come after the deadline (or not at all): a controller too slow for the timing contract.
    late_answers: int = 0
    # real time: how late each step woke after its deadline. A step later than half a period
    # lands its state in the controller's next period beside the following one (a skipped state).
    lateness: Distribution = field(default_factory=Distribution)

    @property
    def safe_after_start(self) -> int:
        """Safe steps once a fresh command had been applied (a controller that stopped, was late)."""
        return self.safe_steps - self.start_safe_steps


class _Pending:
    """A command waiting for the deadline it drives, with the status that followed it."""

    __slots__ = ("read", "received", "status")

    def __init__(self, received: Received, read: float):
        self.received = received
        self.read = read
        self.status: Received | None = None


class PlantNode:
    def __init__(
        self,
        plant: PlantSimulator | RealisticPlant,
        port: Port,
        options: PlantOptions,
        clock: MonotonicClock | None = None,
        stop: threading.Event | None = None,
        on_step: StepHook | None = None,
        on_busy: BusyHook | None = None,
    ):
        self.plant = plant
        self.port = port
        self.opt = options
        self.clock = clock or MonotonicClock()
        self.stop = stop or threading.Event()
        self.on_step = on_step
        # Told when the loop waits (False, until its next deadline; lockstep: until the answer)
        # and when it works again: the log writes inside the waits (hil.idle, or inline).
        self.on_busy = on_busy
        self.stats = PlantStats()
        self._cmd: _Pending | None = None  # the command of the last decision
        self._pending: collections.deque[_Pending] = collections.deque()  # read, not yet due
        self._last_read: _Pending | None = None  # the newest command read (a status follows it)
        self._status: Received | None = None  # the newest status read
        self._safe = False
        self._started = False  # a fresh command has been applied
        self._sample: dict[str, Any] | None = None  # the state published last (true and measured)
        self._open: dict[str, Any] | None = None  # the last decided step, until on_step gets it
        # The last commands applied (tests, diagnosis): bounded, a plant runs for days.
        self.applied: collections.deque[float] = collections.deque(maxlen=APPLIED_KEPT)

    @property
    def last_state(self) -> tuple[float, float] | None:
        """The true state last published (where the step being integrated began)."""
        return (self._sample["x1"], self._sample["x2"]) if self._sample is not None else None

    def _parent_gone(self) -> bool:
        return self.opt.parent_pid is not None and os.getppid() != self.opt.parent_pid

    def _check_bus(self) -> None:
        limit = self.opt.bus_down_timeout
        down = self.port.down_for()
        if limit is not None and down > limit:
            raise BusDown(f"plant: bus down for {down:.1f} s ({self.port.down_reason})")

    def _publish(self, truth: bool = True) -> Sent:
        """State k (``truth``: its FaultTruth first; not while held at x0, where the step stays 0
        and a receiver refuses a step that does not move with the counter as implausible)."""
        p = self.plant
        f = p.fault_now()
        x1, x2 = p.measured()  # with [plant.realism]: noisy and delayed, as the sensor reports it
        with self.port.batch():  # one write where the bus can: the controller woken once a state
            if truth and self.opt.fault_truth:
                self.port.send(FaultTruth(f, p.k & 0xFFFFFF))
            sent = self.port.send(PlantState(x1, x2, safe=self._safe))
        self._sample = {
            "step": p.k, "t": p.t, "x1": p.x1, "x2": p.x2, "x1_measured": x1, "x2_measured": x2,
            "f": f, "published": self.clock.now(), "alive": sent.alive if sent is not None else None,
        }  # fmt: skip
        return sent

    def _take(self, timeout: float) -> tuple[bool, ActuatorCommand | None]:
        """Wait up to ``timeout`` for one frame: (anything arrived?, the new command if any)."""
        r = self.port.receive(timeout)
        if r is None:
            return False, None
        if r.duplicate:
            return True, None
        if r.kind == "actuator_command":
            self.stats.commands += 1
            self._last_read = _Pending(r, self.clock.now())
            self._pending.append(self._last_read)
            return True, r.value
        if r.kind == "controller_status":
            self.stats.statuses += 1
            self._status = r
            if self._last_read is not None and self._last_read.status is None:
                self._last_read.status = r
        return True, None

    def _drain(self) -> None:
        """Everything already queued on the port (a bounded read of a flood: ``CanPort.receive``)."""
        arrived = True
        while arrived:
            arrived = self._take(0.0)[0]

    def _due(self, deadline: float) -> _Pending | None:
        """The newest command that arrived by ``deadline`` (None: none new); the rest stay."""
        newest = None
        while self._pending and self._pending[0].received.time <= deadline:
            newest = self._pending.popleft()
        return newest

    def _apply(self, u: float) -> None:
        self.applied.append(u)
        self.plant.advance(u)
        self.stats.steps += 1

    def _decided(self, u: float, cmd: _Pending | None, deadline: float, wake: float, late: bool) -> None:
        """Integrate the interval of the state published last with ``u``; its record goes out
        at the next decision (its status may still be on the way)."""
        self._emit()
        sample = self._sample or {}
        rec = {**sample, "u": u, "safe": self._safe, "deadline": deadline, "wake": wake,
               "lateness": max(0.0, wake - deadline), "late": late}  # fmt: skip
        if cmd is not None:
            c: ActuatorCommand = cmd.received.value
            rec.update(command_cycle=c.cycle, command_ack=c.ack_alive, command_age=deadline - cmd.received.time,
                       command_u=c.u, command_safe=c.safe, command=cmd)  # fmt: skip
        self._open = rec
        try:
            self._apply(u)
        except BaseException:
            # Not integrated (the plant diverged, the model failed): no step was run, so none is
            # recorded or judged; the run's summary names the state it began from.
            self._open = None
            raise
        finally:
            rec["compute"] = self.clock.now() - wake
            applied = getattr(self.plant, "u_applied", None)
            if applied is not None and applied == applied:  # [plant.realism]: the actuator's u
                rec["u_applied"] = applied

    def _emit(self) -> None:
        rec, self._open = self._open, None
        if rec is None or self.on_step is None:
            return
        cmd = rec.pop("command", None)
        status = cmd.status if cmd is not None and cmd.status is not None else self._status
        if status is not None:
            rec["fault_estimate"], rec["s"] = status.value.fault_estimate, status.value.s
            rec["controller_mode"] = status.value.mode
        self.on_step(rec)

    def run(self) -> PlantStats:
        try:
            with collection_paused():  # as the controller's loop: a period must not pay for one
                if self.opt.lockstep:
                    self._run_lockstep()
                else:
                    self._run_realtime()
                self._await_status()
        finally:
            self._safe = True
            self._emit()
        return self.stats

    def _await_status(self) -> None:
        """The status that follows the last command, for the last step's record: at most Ts."""
        cmd = self._open.get("command") if self._open is not None else None
        end = self.clock.now() + self.opt.ts
        while cmd is not None and cmd.status is None and not self.stop.is_set():
            left = end - self.clock.now()
            if left <= 0 or not self._take(left)[0]:
                return

    def _run_lockstep(self) -> None:
        opt = self.opt
        for k in range(opt.steps):
            frame = self._publish()
            # Only the command answering this state counts: a forged frame (a flood) must also
            # guess the state's counter to reach the port's sequence check at all.
            self.port.expect("actuator_command", lambda cmd, alive=frame.alive: cmd.ack_alive == alive)
            if k == 0:
                # The same frame again at once: the receiver uses a new sequence only once a
                # second frame confirms it, and in lockstep nothing else would come for a while.
                self.port.resend(frame)
            patience = opt.start_timeout if k == 0 else opt.resend_interval * opt.max_resends
            waited = 0.0
            self._busy(False)  # while the controller computes, the log writes the last step
            while True:
                if self.stop.is_set() or self._parent_gone():
                    return
                self._check_bus()
                start = self.clock.now()
                arrived, cmd = self._take(opt.resend_interval)
                if self.port.down_for() == 0.0:  # a down bus is not a silent peer
                    waited += self.clock.now() - start
                if cmd is not None and cmd.ack_alive == frame.alive:
                    break
                if waited >= patience:
                    raise PeerLost(
                        f"plant: no command answering state {k} after {waited:.1f} s "
                        f"({self.stats.resends} re-sends); is the controller running on this bus?"
                    )
                if arrived:
                    continue  # a repeat or an old answer: keep waiting for the real one
                # Nothing for a whole interval: the state or its answer was lost. Send the same
                # frame again (same counter), so the controller answers it or repeats its answer.
                self.port.resend(frame)
                self.stats.resends += 1
            self._busy(True)
            answer = self._pending.pop()
            self._pending.clear()  # the repeats and old answers before it
            now = self.clock.now()
            self._safe = answer.received.value.safe  # said in the next state's safe flag
            self._decided(self._commanded(answer.received.value), answer, now, now, False)
            if self._safe:
                self.stats.safe_steps += 1

    def _commanded(self, cmd: ActuatorCommand) -> float:
        """The u a command asks for: a safe-flagged one asks for this plant's own safe command."""
        return self.opt.safe_command if cmd.safe else cmd.u

    def _busy(self, busy: bool, until: float | None = None) -> None:
        if self.on_busy is not None:
            self.on_busy(busy, until)

    def _receive_until(self, deadline: float) -> None:
        # until the deadline on the host's clock (the log's): this plant's own, unless a test's
        on_host = type(self.clock) is MonotonicClock
        self._busy(False, deadline if on_host else time.monotonic() + (deadline - self.clock.now()))
        while not self.stop.is_set():
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                break
            self._take(remaining)
        self._busy(True)

    def _run_realtime(self) -> None:
        opt = self.opt
        t0 = self.clock.now()
        waiting = opt.plant_start == "wait"
        self._publish()
        self.stats.start_states = 1
        j = 0  # periods since t0 (the held ones included)
        while self.stats.steps < opt.steps:
            j += 1
            deadline = t0 + j * opt.period
            self._receive_until(deadline)
            if self.stop.is_set() or self._parent_gone():
                return
            wake = self.clock.now()
            self._drain()  # late or not: what is queued may have arrived before the deadline
            self.stats.lateness.add(max(0.0, wake - deadline))
            self._check_bus()
            cmd = self._due(deadline)
            if waiting:
                if cmd is None:  # nobody answers yet: x0 again, the clock held at 0
                    if wake - t0 > opt.start_timeout:
                        self.stats.waited = wake - t0
                        raise ControllerAbsent(
                            f"plant: no controller answered within {opt.start_timeout:g} s ([hil] start_timeout): "
                            f"waited for a valid ActuatorCommand while publishing x0 every {opt.ts:g} s "
                            f"({self.stats.start_states} states, {self.stats.commands} commands received)"
                        )
                    self._publish(truth=False)
                    self.stats.start_states += 1
                    continue
                waiting = False
                self.stats.waited = (j - 1) * opt.period
            if cmd is not None:
                self._cmd = cmd
            late = wake - deadline > 0.5 * opt.period
            if late:
                self.stats.late_steps += 1
            c = self._cmd
            fresh = c is not None and deadline - c.received.time <= opt.command_age_limit
            if fresh and c is cmd and c.read > deadline:
                self.stats.queued_taken += 1
            self._safe = not fresh or c.received.value.safe  # type: ignore[union-attr]
            if fresh:
                self._started = True
                alive = self._sample.get("alive") if self._sample is not None else None
                if alive is not None and c.received.value.ack_alive != alive:  # type: ignore[union-attr]
                    self.stats.late_answers += 1
            u = self._commanded(c.received.value) if fresh else opt.safe_command  # type: ignore[union-attr]
            self._decided(u, c if fresh else None, deadline, wake, late)  # counted once integrated
            if self._safe:
                self.stats.safe_steps += 1
                if not self._started:
                    self.stats.start_safe_steps += 1
            if self.stats.steps < opt.steps:
                self._publish()
