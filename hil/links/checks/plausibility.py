"""Plausibility of received values: limits, and the largest change from one sample to the next.

A frame that passed CRC and counter checks can still carry a value its genuine sender
would never send: a foreign frame whose CRC happens to match (1 in 256 for CRC-8), or a
sender gone wrong. Two checks, both from ``[hil.plausibility]``:

* **limits** (every frame): x1, x2 and u inside their ranges;
* **change per sample** (frames in sequence with the last accepted one, ``delta`` counter
  steps later): |x1 - x1_prev| <= delta * dx1, likewise x2 and u; the command's ``Cycle``
  must advance by at least ``delta`` and at most ``delta + max_skipped_cycles`` (the
  controller's overruns skip cycles); ``FaultTruth.Step`` must advance by exactly ``delta``;
  ``ControllerStatus.Overruns`` never falls and grows by at most ``max_skipped_cycles``.

Commands with the safe flag are exempt from the change-per-sample check of u, and so is
the first command after one (the plant applies its own safe command for them, and leaving
SAFE is a legitimate jump). A user DBC without a safe flag signal marks as safe a command
whose value is the safe command (``hil.links.can.dbcmap``), so entering SAFE is not refused there. A new sequence (re-synchronisation) is checked against the
limits only: after a gap the previous value says little.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

_CYCLE_MODULO = 1 << 16
_STEP_MODULO = 1 << 24


@dataclass(frozen=True)
class PlausibilitySettings:
    """The ``[hil.plausibility]`` table."""

    x1: tuple[float, float] = (-50.0, 50.0)
    x2: tuple[float, float] = (-50.0, 50.0)
    dx1: float = 1.0  # largest change of x1 per sample
    dx2: float = 1.0
    u: tuple[float, float] = (-500.0, 500.0)
    du: float = 20.0  # largest change of u per sample (safe commands exempt)
    max_skipped_cycles: int = 100

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and not (len(v) == 2 and v[0] < v[1]):
                raise ValueError(f"{f.name} = {list(v)}: expected [low, high] with low < high")

    def command_ok(self, u: float) -> bool:
        """Whether the controller may send ``u`` at all (the plant would refuse it otherwise)."""
        return self.u[0] <= u <= self.u[1]


def within_limits(p: PlausibilitySettings, kind: str, value: Any) -> bool:
    """The limits check of one decoded value of frame ``kind`` (others always pass)."""
    if kind == "plant_state":
        return p.x1[0] <= value.x1 <= p.x1[1] and p.x2[0] <= value.x2 <= p.x2[1]
    if kind == "actuator_command":
        return value.safe or p.u[0] <= value.u <= p.u[1]
    return True


def plausible_step(p: PlausibilitySettings, kind: str, value: Any, prev: Any, delta: int) -> bool:
    """The change-per-sample check of ``value``, ``delta`` counter steps after ``prev``."""
    if kind == "plant_state":
        return abs(value.x1 - prev.x1) <= delta * p.dx1 and abs(value.x2 - prev.x2) <= delta * p.dx2
    if kind == "actuator_command":
        gap = (value.cycle - prev.cycle) % _CYCLE_MODULO
        if not delta <= gap <= delta + p.max_skipped_cycles:
            return False
        return value.safe or prev.safe or abs(value.u - prev.u) <= delta * p.du
    if kind == "fault_truth":
        return (value.step - prev.step) % _STEP_MODULO == delta
    if kind == "controller_status":  # overruns only grow, by at most the cycles skipped
        return 0 <= value.overruns - prev.overruns <= p.max_skipped_cycles
    return True
