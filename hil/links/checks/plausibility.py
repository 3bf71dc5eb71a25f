"""Plausibility of received values: limits, and the largest rate of change between samples.

A frame that passed CRC and counter checks can still carry a value its genuine sender
would never send: a foreign frame whose CRC happens to match (1 in 256 for CRC-8), or a
sender gone wrong. Two checks, both from ``[hil.plausibility]``:

* **limits** (every frame): x1, x2 and u inside their ranges;
* **rate of change** (frames in sequence with the last accepted one, ``delta`` counter
  steps later): |x1 - x1_prev| <= delta * (dx1_rate * period), likewise x2; u against
  ``du_rate`` over the command's ``Cycle`` advance (the controller's periods between the two
  commands, which an overrun makes more than ``delta``). The command's ``Cycle`` must advance
  by at least ``delta`` and at most ``delta + max_skipped_cycles``; ``FaultTruth.Step`` must
  advance by exactly ``delta``; ``ControllerStatus.Overruns`` never falls and grows by at
  most ``max_skipped_cycles``.

The rates are per second and judged over the time between the two samples **as the sender
sampled them**: the samples between them (counter steps, or controller cycles) times the
sender's ``period`` (the scenario's Ts), not the arrival times. A lockstep run's frames
arrive whenever the other node answers, and a real-time run's with the host's jitter; the
samples' own spacing is what the physics moved over, and it is the same in lockstep, in
real time and in a replay of either. The limit of ``n`` samples is computed as
``n * (rate * period)``: the default rates times Ts = 0.01 are exactly the per-sample limits
of before (1.0 and 20.0), so a Ts = 0.01 run decides every frame as it always did.

Commands with the safe flag are exempt from the rate check of u, and so is
the first command after one (the plant applies its own safe command for them, and leaving
SAFE is a legitimate jump). A user DBC without a safe flag signal marks as safe a command
whose value is the safe command (``hil.links.can.dbcmap``), so entering SAFE is not refused there. A new sequence (re-synchronisation) is checked against the
limits only: after a gap the previous value says little.

``limits_violation`` and ``step_violation`` say what was wrong (``Implausible``: signal,
value, change and limit); ``within_limits`` and ``plausible_step`` are their yes/no forms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

_CYCLE_MODULO = 1 << 16
_STEP_MODULO = 1 << 24

RATE_KEYS = {"dx1": "dx1_rate", "dx2": "dx2_rate", "du": "du_rate"}
"""The per-sample keys of before -> the per-second keys that replaced them."""


@dataclass(frozen=True)
class PlausibilitySettings:
    """The ``[hil.plausibility]`` table, and the senders' sample ``period`` its rates are judged over."""

    x1: tuple[float, float] = (-50.0, 50.0)
    x2: tuple[float, float] = (-50.0, 50.0)
    dx1_rate: float = 100.0  # largest |dx1/dt|, per s (1.0 per sample at Ts = 0.01)
    dx2_rate: float = 100.0
    u: tuple[float, float] = (-500.0, 500.0)
    du_rate: float = 2000.0  # largest |du/dt|, per s (20 per sample at Ts = 0.01; safe commands exempt)
    max_skipped_cycles: int = 100
    # Not a TOML key: the scenario's ts, filled in by hil.links.open for every port it opens.
    period: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and not (len(v) == 2 and v[0] < v[1]):
                raise ValueError(f"{f.name} = {list(v)}: expected [low, high] with low < high")
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period = {self.period!r}: expected a sample period in s > 0")

    def command_ok(self, u: float) -> bool:
        """Whether the controller may send ``u`` at all (the plant would refuse it otherwise)."""
        return self.u[0] <= u <= self.u[1]

    def per_sample(self, key: str) -> float:
        """The largest change of one sample period for rate ``key`` (``dx1_rate``, ...)."""
        return getattr(self, key) * self.period


@dataclass(frozen=True)
class Implausible:
    """Why a value was refused: ``signal`` was ``value``; it changed by ``change`` (None for a
    limits check) against ``limit``, over ``samples`` sample periods of ``period`` s."""

    signal: str
    value: float
    limit: str
    change: float | None = None
    samples: int = 0
    period: float = 0.0

    def __str__(self) -> str:
        if self.change is None:
            return f"{self.signal} = {self.value:.6g} outside {self.limit}"
        span = f" in {self.samples * self.period:.6g} s ({self.samples} x {self.period:g} s)" if self.period else ""
        return f"{self.signal} = {self.value:.6g}: change {self.change:.6g}{span}, limit {self.limit}"


def _range(r: tuple[float, float]) -> str:
    return f"[{r[0]:g}, {r[1]:g}]"


def limits_violation(p: PlausibilitySettings, kind: str, value: Any) -> Implausible | None:
    """The limits check of one decoded value of frame ``kind`` (others always pass): None if it passes."""
    if kind == "plant_state":
        for name in ("x1", "x2"):
            r = getattr(p, name)
            v = getattr(value, name)
            if not r[0] <= v <= r[1]:
                return Implausible(name, v, _range(r))
    elif kind == "actuator_command" and not value.safe and not p.u[0] <= value.u <= p.u[1]:
        return Implausible("u", value.u, _range(p.u))
    return None


def within_limits(p: PlausibilitySettings, kind: str, value: Any) -> bool:
    """The limits check of one decoded value of frame ``kind`` (others always pass)."""
    return limits_violation(p, kind, value) is None


def _rate(p: PlausibilitySettings, name: str, value: float, prev: float, samples: int) -> Implausible | None:
    key = f"d{name}_rate"
    limit = samples * p.per_sample(key)  # n * (rate * Ts): exactly n * 1.0 for 100 per s at Ts = 0.01
    change = abs(value - prev)
    if change <= limit:
        return None
    return Implausible(name, value, f"{limit:.6g} ({key} = {getattr(p, key):g} per s)", change, samples, p.period)


def step_violation(p: PlausibilitySettings, kind: str, value: Any, prev: Any, delta: int) -> Implausible | None:
    """The rate-of-change check of ``value``, ``delta`` counter steps after ``prev``: None if it passes."""
    if kind == "plant_state":
        return _rate(p, "x1", value.x1, prev.x1, delta) or _rate(p, "x2", value.x2, prev.x2, delta)
    if kind == "actuator_command":
        gap = (value.cycle - prev.cycle) % _CYCLE_MODULO
        if not delta <= gap <= delta + p.max_skipped_cycles:
            return Implausible(
                "Cycle", value.cycle, f"{delta}..{delta + p.max_skipped_cycles} (max_skipped_cycles)", gap
            )
        if value.safe or prev.safe:
            return None
        return _rate(p, "u", value.u, prev.u, gap)
    if kind == "fault_truth":
        gap = (value.step - prev.step) % _STEP_MODULO
        return None if gap == delta else Implausible("Step", value.step, f"{delta} (the counter step)", gap)
    if kind == "controller_status":  # overruns only grow, by at most the cycles skipped
        grown = value.overruns - prev.overruns
        if 0 <= grown <= p.max_skipped_cycles:
            return None
        return Implausible("Overruns", value.overruns, f"0..{p.max_skipped_cycles} (max_skipped_cycles)", grown)
    return None


def plausible_step(p: PlausibilitySettings, kind: str, value: Any, prev: Any, delta: int) -> bool:
    """The rate-of-change check of ``value``, ``delta`` counter steps after ``prev``."""
    return step_violation(p, kind, value, prev, delta) is None
