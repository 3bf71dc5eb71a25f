"""Integral sliding mode baseline of Yang et al. (2013), as used in Sec. 5.1 of the paper.

    s = x2 + c1 x1 + c2 * integral(x1)                          (19)
    u = -B(x)^-1 [A(x) + c1 x2 + c2 x1 + k sgn(s)]              (20)

with A = G and B = Q of the nominal model. The integral is forward Euler,
``eta(k+1) = eta(k) + Ts x1(k)``, starting from zero, so s(0) = x2(0) + c1 x1(0) and
the controller has a reaching phase, as in the reference. ISMC differences nothing, so a
gap in the samples (``step(..., periods=n)``) changes nothing in s; the integral advances
one controller period per step, as ANNEFTCS's integrators do. The true sign of eq. (11)
is the default (that is the baseline's chattering); ``sign = "smooth"`` selects eq. (24).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from firmware_model.diagnostics import Diagnostics
from firmware_model.params import Field, ParamError, positive, read_table
from firmware_model.plant_models import ModelError, NominalModel
from firmware_model.sign import SIGN_FUNCTIONS

_FIELDS: dict[str, Field] = {
    "c1": Field("float", positive, "a number > 0"),
    "c2": Field("float", positive, "a number > 0"),
    "k": Field("float", positive, "a number > 0"),
    "sign": Field("str", lambda v: v in SIGN_FUNCTIONS, "'smooth' or 'true'", default="true"),
    "delta": Field("float", positive, "a number > 0", default=0.05),
    "u_max": Field("optional_float", positive, "a number > 0 (omit for none)", default=None),
}


@dataclass(frozen=True)
class IsmcParams:
    ts: float
    model: NominalModel
    c1: float
    c2: float
    k: float
    sign: str
    delta: float
    u_max: float | None

    @classmethod
    def from_table(cls, table: Mapping[str, Any], ts: float, model: NominalModel) -> IsmcParams:
        """Build from a ``[controller.ismc]`` table; raises ``ParamError`` naming the key."""
        if not ts > 0.0:
            raise ParamError("ts", "a number > 0", ts)
        return cls(ts=ts, model=model, **read_table(table, _FIELDS))


class IsmcState(NamedTuple):
    integral_x1: float


class Ismc:
    """The integral SMC baseline: ``step(x1, x2)`` once per sample period Ts.

    It has no fault estimator; ``fhat`` and ``fault_estimate`` read 0.
    """

    def __init__(self, params: IsmcParams):
        self.params = params
        self._sgn = SIGN_FUNCTIONS[params.sign]
        self.reset()

    def reset(self) -> None:
        self._state = IsmcState(0.0)
        self.diagnostics = Diagnostics()

    @property
    def state(self) -> IsmcState:
        return self._state

    @state.setter
    def state(self, value: IsmcState) -> None:
        self._state = value

    def restart_history(self) -> None:
        """ISMC keeps no previous sample; nothing to forget."""

    def step(self, x1: float, x2: float, adapt: bool = True, periods: int = 1) -> float:
        """One sample period: the command u(k). ``periods`` (plant periods since the
        previous sample) is accepted for the same interface as ANNEFTCS and not used: the
        integral is forward Euler over one controller period per step, also after a gap (the
        lost samples' x1 is unknown, and n Ts x1(k) would extrapolate this one over them)."""
        if periods < 1:
            raise ValueError(f"periods = {periods}: expected a whole number >= 1")
        p = self.params
        eta = self._state.integral_x1
        s = x2 + p.c1 * x1 + p.c2 * eta
        # The nominal G and Q, guarded inline (a helper call would cost some 3 % of a step;
        # anneftcs.py has the same lines): any failure is a ModelError, raised before the state
        # changes. try costs nothing unless something raises.
        model = p.model
        try:
            g = model.G(x1, x2)
        except Exception as exc:
            raise ModelError.raised(model, "G", x1, x2, exc) from exc
        try:
            q = model.Q(x1, x2)
        except Exception as exc:
            raise ModelError.raised(model, "Q", x1, x2, exc) from exc
        try:
            # One test: g * 0 and q * 0 are both zero exactly when g and q are finite (inf * 0
            # and nan * 0 are nan), and then 0 != q exactly when q is not zero.
            usable = g * 0.0 == q * 0.0 != q
        except TypeError:  # g or q is not a number
            usable = False
        if not usable:
            raise ModelError.unusable(model, x1, x2, g, q)
        u1 = -(g + p.c1 * x2 + p.c2 * x1)
        u2 = -p.k * self._sgn(s, p.delta)
        u = (u1 + u2) / q
        saturated = False
        if p.u_max is not None and abs(u) > p.u_max:
            u = math.copysign(p.u_max, u)
            saturated = True
        if adapt:
            self._state = IsmcState(eta + p.ts * x1)
        self.diagnostics = Diagnostics(s, 0.0, 0.0, u1, u2, u, saturated)
        return u
