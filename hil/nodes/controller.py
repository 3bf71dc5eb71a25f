"""The controller node: read -> update -> write, once per sample period, and nothing else.

* **read**: take every value the port has delivered; keep the newest valid
  ``PlantState`` (and ``FaultTruth``, which is logged, never used for control).
* **update**: the supervisor decides the mode (INIT, RUN, SAFE) from the age of the
  newest state; the firmware controller is stepped on fresh states only.
* **write**: ``ActuatorCommand`` and ``ControllerStatus``.

Real-time mode runs on absolute deadlines of a monotonic clock, placed a fraction of a
period after the plant's state arrivals and tracking them (``PhaseTracker``), so that each
cycle finds exactly one fresh state whatever the plant's clock; an overrun skips whole
periods and counts them (no catch-up burst). Lockstep
mode runs one cycle per fresh state and re-sends the last command when the plant
re-sends a state whose answer was lost.

Modes come from ``hil.nodes.supervisor.Supervisor``. Watchdog: when the newest valid state is
older than ``max_state_age`` the node enters SAFE: it sends the safe command (0) and
freezes adaptation. Fresh states then step the controller with ``adapt=False``
(restarting its derivative history on the first), so that after ``recover_cycles`` fresh
cycles it returns to RUN without a derivative kick.

A gap in the states: the firmware differences consecutive samples, so the node tells it
how many plant periods lie between the state it uses and the one it used last (the
4-bit alive-counter delta; ``step(..., periods=n)``), and the differences span the time
that really passed. Up to ``max_periods`` (the E2E window ``[hil.e2e] max_delta``, 3 in
real time; 1 in lockstep, where a lost state is re-sent) that is exact enough; beyond it,
after the node entered SAFE, after a command fault, or when the arrival times say the
counter wrapped, the history restarts instead. The cycle record says which (``periods``,
``restart``), so that replay steps the firmware the same way. In lockstep the age is the plant's
logical time (the cycle answers the newest state: age 0), so no pause of either process
can put it in SAFE; wall-clock time there only bounds the wait for a silent peer.

Bus faults (the interface down, bus-off): the port drops what it cannot send and counts
it, so the loop goes on; no valid state arrives, and the watchdog puts the node in SAFE
as for lost frames, and RUN again after ``recover_cycles`` fresh states once the bus is
back. A bus with nothing sent or received for longer than ``bus_down_timeout`` ends the
run: the loop stops (``bus_down`` says why), the summary and the log are still written,
and the CLI exits with code 4. In lockstep the peer timeout only counts while the bus is
up: a down bus is the bus-down limit's business, not a lost peer's.

No absurd command is ever sent: when the firmware model fails (a user model raises, Q is
0) or computes a u that is not finite or lies outside ``command_limits`` (the plant would
refuse it), the node restores the firmware state from before that step, enters SAFE and
reports a ``command_fault`` event.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_model import Controller
from hil.errors import UserError
from hil.links.base import Port, Received, Sent
from hil.log.stats import Distribution
from hil.nodes.clock import MonotonicClock, collection_paused
from hil.nodes.options import ControllerOptions
from hil.nodes.supervisor import Supervisor, SupervisorSettings
from hil.trace import cycle_record
from hil.values import ActuatorCommand, ControllerStatus

Hook = Callable[[dict[str, Any]], None]


class PeerLost(UserError):
    """The other node stopped answering."""


@dataclass
class ControllerStats:
    cycles: int = 0
    stepped: int = 0
    overruns: int = 0
    safe_cycles: int = 0
    mode_changes: int = 0
    resent_commands: int = 0
    command_faults: int = 0
    skipped_states: int = 0  # fresh states replaced by a newer one before a cycle used them
    loop_seconds: float = 0.0  # from the plant ready (``on_ready`` returned) to the loop's end: no start-up
    # Streaming (bounded size): a node runs for days.
    lateness: Distribution = field(default_factory=Distribution)
    compute: Distribution = field(default_factory=Distribution)
    state_age: Distribution = field(default_factory=Distribution)


class ControllerNode:
    def __init__(
        self,
        controller: Controller,
        port: Port,
        options: ControllerOptions,
        clock: MonotonicClock | None = None,
        on_cycle: Hook | None = None,
        on_event: Hook | None = None,
        on_fault_truth: Hook | None = None,
        stop: threading.Event | None = None,
        on_busy: Callable[..., None] | None = None,
    ):
        self.ctrl = controller
        self.port = port
        self.opt = options
        self.clock = clock or MonotonicClock()
        self.on_cycle = on_cycle
        self.on_event = on_event
        self.on_fault_truth = on_fault_truth
        # on_busy(busy, until=None): tells a log writer when to stay away (hil.idle)
        self._busy = on_busy or (lambda busy, until=None: None)
        self.stop = stop or threading.Event()
        self.stats = ControllerStats()
        self.supervisor = Supervisor(SupervisorSettings(options.state_age_limit, options.recover_cycles))
        self._latest: Received | None = None
        self._latest_new = False
        self._fault: Received | None = None
        self._used_alive: int | None = None  # counter of the last state the firmware learnt from
        self._used_time = 0.0  # its arrival time
        self._safe_since_used = False  # the node entered SAFE after that state
        self._answered = 0  # counter of the newest state answered (AckAlive)
        self._step0 = 0
        self._cycle = 0
        self._overrun_drain = False  # states replaced while catching up after an overrun
        self._last_u = options.safe_command
        self._last_cmd: Sent | None = None
        self.bus_down: str | None = None  # why the run ended on a down bus

    # ------------------------------------------------------------------ helpers
    def _event(self, kind: str, message: str) -> None:
        if self.on_event is not None:
            self.on_event({"time": self.clock.now(), "kind": kind, "message": message})

    @property
    def mode(self) -> str:
        return self.supervisor.mode

    def _changed(self, reason: str | None) -> None:
        if reason is not None:
            self._event("mode", reason)
            self.stats.mode_changes += 1

    def _command_fault(self, u: float | None, exc: Exception | None) -> str:
        """Why a computed command must not go out, or "" when it may."""
        if exc is not None:
            return f"command fault: the firmware model failed ({type(exc).__name__}: {exc})"
        lo, hi = self.opt.command_limits
        if not math.isfinite(u) or not lo <= u <= hi:  # type: ignore[arg-type]
            return f"command fault: computed u = {u!r} is outside [{lo:g}, {hi:g}]"
        return ""

    def _absorb(self, r: Received) -> bool:
        """Take one received value; return True for a fresh plant state."""
        if r.kind == "plant_state":
            if r.duplicate:
                if self.opt.lockstep and self._last_cmd is not None:
                    self.port.resend(self._last_cmd)
                    self.stats.resent_commands += 1
                return False
            if self._latest_new and self.mode != "INIT" and not self._overrun_drain:
                # Two states in one period: the older is never used. Say so (it should not
                # happen while the schedule tracks the plant; see PhaseTracker).
                self.stats.skipped_states += 1
                self._event("skipped_state", f"state {self._latest.alive} replaced before use")  # type: ignore[union-attr]
            self._latest, self._latest_new = r, True
            return True
        if r.kind == "fault_truth" and not r.duplicate:  # a re-sent copy carries no value
            self._fault = r
            if self.on_fault_truth is not None:
                self.on_fault_truth({"step": r.value.step, "f": r.value.f, "timestamp": r.time})
        return False

    def _bus_gone(self) -> bool:
        """True (and ``bus_down`` set) once the bus has been down longer than allowed."""
        if self.bus_down is None:
            down = self.port.down_for()
            if down > self.opt.bus_down_timeout:
                self.bus_down = f"down for {down:.1f} s ({self.port.down_reason})"
                self._event("bus_down_timeout", f"bus {self.bus_down}: the run ends")
        return self.bus_down is not None

    def _wait_state(self, timeout: float, what: str) -> None:
        """Wait for a fresh state; ``PeerLost`` after ``timeout`` s of silence on a working bus.

        Returns without one when ``stop`` is set or the bus is gone (``_bus_gone``).
        """
        end = self.clock.now() + timeout
        while not self.stop.is_set() and not self._bus_gone():
            now = self.clock.now()
            if self.port.down_for() > 0.0:
                end = max(end, now + timeout)  # silence while the bus is down is not the peer's
            remaining = end - now
            if remaining <= 0:
                break
            r = self.port.receive(min(remaining, 0.1))
            if r is not None and self._absorb(r):
                return
        if not self.stop.is_set() and self.bus_down is None:
            raise PeerLost(
                f"no PlantState received for {timeout:g} s ({what}); is the plant running on this bus?"
            )

    def _periods(self, state: Received) -> int | None:
        """Plant periods since the state the firmware last used; None: restart its history."""
        if self._used_alive is None:
            return None
        delta = (state.alive - self._used_alive) & 0xF
        if delta == 1:
            return 1
        if not 2 <= delta <= self.opt.max_periods or self._safe_since_used:
            return None
        # The counter wraps at 16: a gap of 16 + delta periods shows in the arrival times.
        if state.time - self._used_time > (delta + 0.5) * self.opt.ts:
            return None
        return delta

    # ------------------------------------------------------------------ one cycle
    def cycle(self, k: int, deadline: float, wake: float) -> dict[str, Any]:
        """update -> write for cycle ``k`` (the read already happened).

        The clock is read once, at the start: that ``now`` is the cycle's time for the
        state age (the watchdog's input) and is recorded, so that ``hil replay --frames``
        gives a replayed node the very same time (``hil.diagnose.framereplay``).
        """
        opt = self.opt
        now = self.clock.now()
        state = self._latest
        fresh, self._latest_new = self._latest_new, False
        age = now - state.time if state is not None else None
        # Lockstep: the plant's logical time; the cycle answers the newest state (age 0).
        watchdog_age = (0.0 if fresh else age) if opt.lockstep else age
        was_init, was_safe = self.mode == "INIT", self.mode == "SAFE"
        self._changed(self.supervisor.cycle(fresh, watchdog_age))
        if self.mode == "SAFE" and not was_safe:
            self._safe_since_used = True
        if was_init and self.mode == "RUN":
            # Cycle k answers plant sample step0 + k: FaultTruth comes with the first state, if at all.
            self._step0 = self._fault.value.step - k if self._fault is not None else 0

        stepped = restart = adapt = faulted = False
        x1 = x2 = None
        periods: int | None = None
        if fresh and state is not None and self.mode in ("RUN", "SAFE"):
            x1, x2 = state.value.x1, state.value.x2
            self._answered = state.alive
            periods = self._periods(state)
            if periods is None:
                self.ctrl.restart_history()
                restart = True
                periods = 1
            adapt = self.mode == "RUN"
            before = self.ctrl.state
            u_ctrl: float | None = None
            try:
                u_ctrl = self.ctrl.step(x1, x2, adapt, periods)
                why = self._command_fault(u_ctrl, None)
            except Exception as exc:  # a user model may raise anything; the loop must go on, safely
                why = self._command_fault(None, exc)
            stepped = True
            self.stats.stepped += 1
            if why:
                # Undo the step: nothing learnt from it, and the next one restarts its history.
                faulted = True
                self.ctrl.state = before
                self._used_alive = None
                self.stats.command_faults += 1
                self._event("command_fault", why)
                self._changed(self.supervisor.command_fault(why))
            else:
                self._used_alive, self._used_time = state.alive, state.time
                self._safe_since_used = False
                if adapt:
                    self._last_u = u_ctrl  # type: ignore[assignment]
        if self.mode == "SAFE":
            u = opt.safe_command
            self.stats.safe_cycles += 1
        else:
            u = self._last_u
        d = self.ctrl.diagnostics

        self._cycle = k
        if self.mode != "INIT":
            first = self._last_cmd is None
            self._last_cmd = self.port.send(
                ActuatorCommand(u, self._answered, k & 0xFFFF, safe=self.mode == "SAFE")
            )
            if first:
                # Its copy confirms the new sequence at the plant (hil.links.checks.e2e), so the
                # plant uses this first answer, not the next one: in real time too, where a
                # waiting plant (plant_start = "wait") starts its clock on it.
                self.port.resend(self._last_cmd)
            self.port.send(
                ControllerStatus(self.mode, d.fault_estimate, d.s, min(self.stats.overruns, 0xFFFF))
            )
        done = self.clock.now()

        fault = self._fault.value if self._fault is not None else None
        rec = cycle_record(
            cycle=k,
            t=(self._step0 + k) * opt.ts,
            plant_step=fault.step if fault is not None else None,
            deadline=deadline,
            wake=wake,
            compute=done - wake,
            state_age=age,
            x1=x1,
            x2=x2,
            f=fault.f if fault is not None else None,
            u=u,
            diagnostics=d,
            mode=self.mode,
            stepped=stepped,
            adapt=adapt,
            restart=restart,
            command_fault=faulted,
            periods=periods,
        )
        rec["now"] = now
        st = self.stats
        st.cycles += 1
        st.lateness.add(wake - deadline)
        st.compute.add(done - wake)
        if age is not None:
            st.state_age.add(age)
        if self.on_cycle is not None:
            self.on_cycle(rec)
        return rec

    # ------------------------------------------------------------------ loops
    def run(self, on_ready: Callable[[], None] | None = None) -> ControllerStats:
        """Run until ``cycles`` are done or ``stop`` is set; always ends with the safe command.

        ``on_ready`` is called when the node is about to wait for its first state (``hil run``
        starts the plant there).
        """
        try:
            with collection_paused():
                if on_ready is not None:
                    on_ready()
                started = time.perf_counter()
                try:
                    if self.opt.lockstep:
                        self._run_lockstep()
                    else:
                        self._run_realtime()
                finally:
                    self.stats.loop_seconds = time.perf_counter() - started
        finally:
            self._shutdown()
        if self.bus_down is not None:
            unsent = self.port.down_for() > 0.0
            self.bus_down += "; the run ended with the safe command " + ("unsent" if unsent else "sent")
        return self.stats

    def _shutdown(self) -> None:
        self._changed(self.supervisor.stop())
        try:
            cycle = (self._cycle + 1) & 0xFFFF  # in sequence, so the plant takes it
            self.port.send(ActuatorCommand(self.opt.safe_command, self._answered, cycle, safe=True))
            self.port.send(ControllerStatus("STOPPED", 0.0, 0.0, min(self.stats.overruns, 0xFFFF)))
        except UserError:
            pass  # the bus is gone; nothing more can be sent

    def _run_lockstep(self) -> None:
        opt = self.opt
        k = 0
        while (opt.cycles is None or k < opt.cycles) and not self.stop.is_set():
            if not self._latest_new:
                self._busy(False)
                self._wait_state(opt.start_timeout if k == 0 else opt.peer_timeout, f"lockstep cycle {k}")
                if self.stop.is_set() or self.bus_down is not None:
                    break
            self._busy(True)
            now = self.clock.now()
            self.cycle(k, now, now)
            k += 1
        self._busy(False)

    def _receive_until(self, until: float) -> None:
        """Take frames as they arrive while waiting for the next cycle.

        Reading the bus in the idle part of the period keeps it out of the cycle's compute
        time; the arrival times (kernel timestamps) are the same either way.
        """
        while not self.stop.is_set():
            remaining = until - self.clock.now()
            if remaining <= 0:
                return
            r = self.port.receive(remaining)
            if r is not None:
                self._absorb(r)

    def _run_realtime(self) -> None:
        """Cycles on deadlines that track the plant's clock (see ``PhaseTracker``)."""
        opt = self.opt
        ts = opt.ts
        self._wait_state(opt.start_timeout, "start of the real-time run")
        if self.stop.is_set() or self.bus_down is not None:
            return
        while (r := self.port.receive(0.0)) is not None:  # states queued while starting up
            self._absorb(r)
        # Cycles run a fixed phase after the plant's ticks; the first one not in the past.
        track = PhaseTracker(ts, opt.phase * ts)
        deadline = self._latest.time + track.offset  # type: ignore[union-attr]
        now = self.clock.now()
        if deadline < now:
            deadline += math.ceil((now - deadline) / ts) * ts
        k = 0
        while (opt.cycles is None or k < opt.cycles) and not self.stop.is_set() and not self._bus_gone():
            wakes = deadline - getattr(self.clock, "spin", 0.0)
            # the log writer and the live publisher work until then (hil.idle), on the host's clock
            self._busy(False, time.monotonic() + (wakes - self.clock.now()))
            self._receive_until(wakes)
            wake = self.clock.sleep_until(deadline)
            self._busy(True)
            late = wake - deadline
            if late >= track.period:
                missed = int(late / track.period)
                self.stats.overruns += missed
                self._event("overrun", f"cycle {k} woke {late * 1e3:.2f} ms late: skipped {missed} cycle(s)")
                k += missed
                if opt.cycles is not None and k >= opt.cycles:
                    break
                deadline += missed * track.period
                self._overrun_drain = True  # what arrived meanwhile is counted as the overrun
            while (r := self.port.receive(0.0)) is not None:
                self._absorb(r)
            self._overrun_drain = False
            arrival = self._latest.time if self._latest_new and self._latest is not None else None
            self.cycle(k, deadline, wake)
            deadline = track.next_deadline(deadline, arrival)
            k += 1
        self._busy(False)


class PhaseTracker:
    """Keeps the cycles ``offset`` s after the plant's state arrivals, whatever its clock.

    The plant owns time: its crystal is not the controller's (0.2 % apart reaches in 20 s
    what 50 ppm reaches in 13 minutes). Deadlines on the controller's clock alone slide
    through the plant's phase, and at each crossing one period has no fresh state and the
    next has two. So each fresh state's arrival (the kernel's receive time) corrects the
    schedule, as a second-order phase-locked loop: with e = deadline - (arrival + offset),
    the next deadline moves by -KAPPA e and the period estimate by -LAMBDA e (critically
    damped, time constant ~20 cycles). An error beyond a quarter period (a late burst, a
    paused plant) is clipped, so one odd arrival cannot throw the schedule. A cycle with no
    fresh state (a lost frame) leaves the schedule as it is.
    """

    KAPPA = 0.1
    LAMBDA = 0.0025

    __slots__ = ("limit", "nominal", "offset", "period")

    def __init__(self, ts: float, offset: float) -> None:
        self.nominal = ts
        self.period = ts
        self.offset = offset
        self.limit = ts / 4

    def next_deadline(self, deadline: float, arrival: float | None) -> float:
        """The deadline after ``deadline``, given the arrival time of the state it used."""
        if arrival is None:
            return deadline + self.period
        err = min(max(deadline - (arrival + self.offset), -self.limit), self.limit)
        # A plant clock off by more than 5 % is a configuration error, not drift to follow.
        self.period = min(max(self.period - self.LAMBDA * err, 0.95 * self.nominal), 1.05 * self.nominal)
        return deadline + self.period - self.KAPPA * err
