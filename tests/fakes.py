"""Scripted clock and port for testing the nodes without a bus or real time."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from hil.links.base import Received
from hil.links.can.codec import Encoder
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, PlantState


class FakeClock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> float:
        self.t = max(self.t, deadline)
        return self.t


class ScriptedPlantPort:
    """Delivers PlantState k at time k*ts when ``script(k)`` gives (x1, x2); None drops it.

    Records every value the controller sends, with the time it was sent.
    """

    def __init__(self, clock: FakeClock, ts: float, script: Callable[[int], tuple[float, float] | None]):
        self.clock = clock
        self.ts = ts
        self.script = script
        self.next_k = 0
        self.alive = 0
        self.sent: list[tuple[float, Any]] = []
        self._pending: list[Received] = []

    def _produce(self) -> None:
        while self.next_k * self.ts <= self.clock.t + 1e-12:
            k = self.next_k
            self.next_k += 1
            x = self.script(k)
            if x is None:
                self.alive = (self.alive + 1) & 0xF  # the plant sent it; the bus lost it
                continue
            self._pending.append(Received("fault_truth", FaultTruth(0.0, k), self.alive, 0, k * self.ts))
            self._pending.append(Received("plant_state", PlantState(*x), self.alive, 0, k * self.ts))
            self.alive = (self.alive + 1) & 0xF

    def receive(self, timeout: float) -> Received | None:
        self._produce()
        if not self._pending:
            self.clock.t += timeout
            self._produce()
        return self._pending.pop(0) if self._pending else None

    def expect(self, kind: str, check: Callable[[Any], bool] | None) -> None:
        """The script decides what arrives; nothing to filter."""

    def send(self, value: Any):
        self.sent.append((self.clock.t, value))
        return Encoder().encode(value)

    def batch(self):
        """Each value is recorded as it is sent."""
        return contextlib.nullcontext()

    def resend(self, frame) -> None:
        self.sent.append((self.clock.t, frame))

    def close(self) -> None:
        """Nothing to release."""

    down_reason = ""

    def down_for(self) -> float:
        """This scripted bus never goes down (tests/test_bus_faults.py has one that does)."""
        return 0.0

    def commands(self) -> list[tuple[float, ActuatorCommand]]:
        return [(t, v) for t, v in self.sent if isinstance(v, ActuatorCommand)]

    def statuses(self) -> list[tuple[float, ControllerStatus]]:
        return [(t, v) for t, v in self.sent if isinstance(v, ControllerStatus)]
