"""The plant emulator node: integrates the plant and its fault, publishes state every Ts.

At sample k it publishes ``FaultTruth(k)`` then ``PlantState(k)``; the newest valid
``ActuatorCommand`` received by the next sample is held over [t_k, t_k+1) (zero-order
hold) and integrated. Without a valid command for ``command_timeout`` (default 3 Ts)
it applies the safe command and says so in the state frames' safe flag; a command that
carries the safe flag also gets the plant's own safe command, whatever its u.

Lockstep (for CI): after publishing state k it waits for the command that answers it
(``AckAlive`` = the state's alive counter) before integrating to k+1. A lost frame is
recovered by re-sending the same state frame, same counter, every ``resend_interval``,
(the first state goes out twice at once: its copy confirms the new sequence, see ``hil.links.checks.e2e``),
at most ``max_resends`` times (waiting ``start_timeout`` for the very first answer);
then the run ends with ``PeerLost``, never a hang.

Bus faults: a state the port cannot send is dropped; without commands the watchdog applies
the safe command meanwhile. A bus with nothing sent or received for ``bus_down_timeout``
(None: no limit) ends the run with ``BusDown``; the re-send budget of lockstep only counts
while the bus is up.
"""

from __future__ import annotations

import collections
import os
import threading
from dataclasses import dataclass, field

from hil.errors import BusDown
from hil.links.base import Port, Sent
from hil.log.stats import Distribution
from hil.nodes.clock import MonotonicClock, collection_paused
from hil.nodes.controller import PeerLost
from hil.nodes.options import PlantOptions
from hil.sim.plant import PlantSimulator
from hil.sim.realism import RealisticPlant
from hil.values import ActuatorCommand, FaultTruth, PlantState

APPLIED_KEPT = 10_000  # commands ``PlantNode.applied`` remembers


@dataclass
class PlantStats:
    steps: int = 0
    safe_steps: int = 0
    resends: int = 0
    commands: int = 0
    # real time: how late each step woke after its deadline. A step later than half a period
    # lands its state in the controller's next period beside the following one (a skipped state).
    lateness: Distribution = field(default_factory=Distribution)


class PlantNode:
    def __init__(
        self,
        plant: PlantSimulator | RealisticPlant,
        port: Port,
        options: PlantOptions,
        clock: MonotonicClock | None = None,
        stop: threading.Event | None = None,
    ):
        self.plant = plant
        self.port = port
        self.opt = options
        self.clock = clock or MonotonicClock()
        self.stop = stop or threading.Event()
        self.stats = PlantStats()
        self._cmd: ActuatorCommand | None = None
        self._cmd_time = -1e300
        self._safe = False
        # The last commands applied (tests, diagnosis): bounded, a plant runs for days.
        self.applied: collections.deque[float] = collections.deque(maxlen=APPLIED_KEPT)

    def _parent_gone(self) -> bool:
        return self.opt.parent_pid is not None and os.getppid() != self.opt.parent_pid

    def _check_bus(self) -> None:
        limit = self.opt.bus_down_timeout
        down = self.port.down_for()
        if limit is not None and down > limit:
            raise BusDown(f"plant: bus down for {down:.1f} s ({self.port.down_reason})")

    def _publish(self) -> Sent:
        p = self.plant
        self.port.send(FaultTruth(p.fault_now(), p.k & 0xFFFFFF))
        x1, x2 = p.measured()  # with [plant.realism]: noisy and delayed, as the sensor reports it
        return self.port.send(PlantState(x1, x2, safe=self._safe))

    def _take(self, timeout: float) -> tuple[bool, ActuatorCommand | None]:
        """Wait up to ``timeout`` for one frame: (anything arrived?, the new command if any)."""
        r = self.port.receive(timeout)
        if r is None:
            return False, None
        if r.kind == "actuator_command" and not r.duplicate:
            self._cmd, self._cmd_time = r.value, r.time
            self.stats.commands += 1
            return True, r.value
        return True, None

    def _apply(self, u: float) -> None:
        self.applied.append(u)
        self.plant.advance(u)
        self.stats.steps += 1

    def run(self) -> PlantStats:
        try:
            with collection_paused():  # as the controller's loop: a period must not pay for one
                if self.opt.lockstep:
                    self._run_lockstep()
                else:
                    self._run_realtime()
        finally:
            self._safe = True
        return self.stats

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
            self._apply(self._commanded(cmd))

    def _commanded(self, cmd: ActuatorCommand) -> float:
        """The u a command asks for: a safe-flagged one asks for this plant's own safe command."""
        return self.opt.safe_command if cmd.safe else cmd.u

    def _run_realtime(self) -> None:
        opt = self.opt
        t0 = self.clock.now()
        for k in range(opt.steps + 1):
            if k > 0:
                deadline = t0 + k * opt.period
                while not self.stop.is_set():
                    remaining = deadline - self.clock.now()
                    if remaining <= 0:
                        break
                    self._take(remaining)  # keeps the newest valid command
                if self.stop.is_set() or self._parent_gone():
                    return
                self.stats.lateness.add(max(0.0, self.clock.now() - deadline))
                self._check_bus()
                fresh = self._cmd is not None and self.clock.now() - self._cmd_time <= opt.command_age_limit
                self._safe = not fresh or (self._cmd is not None and self._cmd.safe)
                u = self._commanded(self._cmd) if fresh and self._cmd is not None else opt.safe_command
                if self._safe:
                    self.stats.safe_steps += 1
                self._apply(u)
            if k < opt.steps:
                self._publish()
