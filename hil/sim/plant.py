"""The continuous plant of class (1), integrated with fixed-step RK4 under zero-order hold.

    x1' = x2 + f(t)
    x2' = G(x) + Q(x) u

The command is held constant over each sample period; the period is split into
``substeps`` RK4 steps (default 10, i.e. Ts/10). Times are computed from integer
indices so that a run is reproducible to the bit.

The built-in models under a fault profile of built-in pieces take a native path
(``hil.sim._native``, built with the package where a C compiler is found) that gives the same
bits as ``_rk4`` below, about ten times faster; ``HIL_NO_NATIVE=1`` in the environment turns
it off (for A/B timing).
"""

from __future__ import annotations

import math
import os
import struct
import weakref
from collections.abc import Callable

from firmware_model import SYSTEM_17, SYSTEM_21, ModelError, NominalModel
from hil.errors import UserError
from hil.scenario.faults import FaultProfile

try:
    from hil.sim import _native
except ImportError:  # built without a C compiler: the Python path alone
    _native = None  # type: ignore[assignment]

# The models and fault pieces the native path knows, by the codes of hil/sim/_native.c.
_NATIVE_MODELS = {(SYSTEM_17.G, SYSTEM_17.Q): 17, (SYSTEM_21.G, SYSTEM_21.Q): 21}
_NATIVE_PIECES = {"constant": 0, "step": 0, "ramp": 1, "chirp": 2, "sine": 3}


def scaled_model(base: NominalModel, g: float, q: float) -> NominalModel:
    """``base`` with its drift scaled by ``g`` and its input gain by ``q`` (plant realism's
    ``g_scale`` and ``input_gain``); remembered, so that the native path can integrate it."""
    G, Q = base.G, base.Q
    true_G: Callable[[float, float], float] = G if g == 1.0 else (lambda x1, x2: g * G(x1, x2))
    true_Q: Callable[[float, float], float] = Q if q == 1.0 else (lambda x1, x2: q * Q(x1, x2))
    scaled = ", ".join(s for s in (f"G x{g:g}" if g != 1.0 else "", f"Q x{q:g}" if q != 1.0 else "") if s)
    model = NominalModel(f"{base.name} ({scaled})", true_G, true_Q)
    code = _NATIVE_MODELS.get((G, Q))
    if code is not None:
        _SCALED[model] = (code, float(g), float(q))
    return model


# A scaled built-in model -> (model code, g, q), for as long as the model lives. A scale of
# 1.0 multiplies in C where Python calls the unscaled function: 1.0 * x is x, to the bit.
_SCALED: weakref.WeakKeyDictionary[NominalModel, tuple[int, float, float]] = weakref.WeakKeyDictionary()


def native_available() -> bool:
    """True when the native RK4 is built and not turned off by ``HIL_NO_NATIVE=1``."""
    return _native is not None and os.environ.get("HIL_NO_NATIVE", "") in ("", "0")


def _native_args(
    model: NominalModel, fault: Callable[[float], float]
) -> tuple[int, bytes, float, float] | None:
    """(model code, packed pieces, g, q) when the native path can integrate this plant, else None."""
    code, g, q = _SCALED.get(model, (_NATIVE_MODELS.get((model.G, model.Q)), 1.0, 1.0))
    if code is None or not isinstance(fault, FaultProfile) or not native_available():
        return None
    if any(p.kind not in _NATIVE_PIECES for p in fault.pieces):
        return None
    fields = [
        (_NATIVE_PIECES[p.kind], p.start, p.end, p.value, p.slope, p.amplitude, p.period, p.phase,
         p.offset, p.f0, p.f1)
        for p in fault.pieces
    ]  # fmt: skip
    return code, b"".join(struct.pack("<11d", *f) for f in fields), g, q


class PlantDiverged(UserError):
    """The plant state left the floating-point range: the loop is unstable."""


class PlantModelError(UserError):
    """The plant's G or Q raised, or returned something that is not a finite number."""


class _Found(Exception):
    """Carries the first failing G or Q call out of a watched re-run of a period."""

    def __init__(self, error: ModelError, cause: BaseException | None):
        super().__init__(str(error))
        self.error = error
        self.cause = cause


class PlantSimulator:
    """The plant and its fault, advanced one sample period at a time."""

    def __init__(
        self,
        model: NominalModel,
        fault: Callable[[float], float],
        x0: tuple[float, float],
        ts: float,
        substeps: int = 10,
        native: bool = True,
    ):
        """``native=False``: always the Python path (tests compare the two)."""
        if ts <= 0.0:
            raise ValueError(f"ts must be > 0, got {ts}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.model = model
        self.fault = fault
        self.ts = ts
        self.substeps = substeps
        self.x0 = (float(x0[0]), float(x0[1]))
        self._native = _native_args(model, fault) if native else None
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.x1, self.x2 = self.x0

    @property
    def t(self) -> float:
        return self.k * self.ts

    def fault_now(self) -> float:
        return self.fault(self.t)

    def measured(self) -> tuple[float, float]:
        """The state a controller is sent: the true one (an ideal sensor; see hil.sim.realism)."""
        return self.x1, self.x2

    def advance(self, u: float) -> None:
        """Integrate from sample k to k+1 holding the command ``u``."""
        G, Q, f = self.model.G, self.model.Q, self.fault
        n = self.substeps
        h = self.ts / n
        half = 0.5 * h
        failure: Exception | None = None
        x1 = x2 = math.nan
        try:
            if self._native is not None and type(u) is float:
                code, pieces, g, q = self._native
                x1, x2 = _native.period(code, pieces, self.x1, self.x2, u, self.k * n, n, h, g, q)
            else:
                x1, x2 = self._rk4(u, G, Q, f, n, h, half)
        except Exception as exc:  # explained below, off the common path
            failure = exc
        if failure is not None or not (math.isfinite(x1) and math.isfinite(x2)):
            error = self._explain(u, failure)
            self.x1 = self.x2 = math.nan
            raise error from None
        self.x1, self.x2 = x1, x2
        self.k += 1

    def _explain(self, u: float, failure: Exception | None) -> Exception:
        """Why the period from sample k failed: a bad G or Q value, or divergence.

        The period is integrated again from the same state with G and Q watched, to name
        the first call that raised or turned finite inputs into something that is not a
        finite number. Overflow is divergence: the state grew too large for G (e.g. exp),
        not a mistake in the model.
        """
        model = self.model

        def watched(name: str, fn):
            def call(x1: float, x2: float) -> float:
                try:
                    value = fn(x1, x2)
                except Exception as exc:
                    raise _Found(ModelError.raised(model, name, x1, x2, exc), exc) from None
                if math.isfinite(x1) and math.isfinite(x2) and not _is_finite(value):
                    raise _Found(ModelError.not_finite(model, name, x1, x2, value), None)
                return value

            return call

        found: _Found | None = None
        n = self.substeps
        h = self.ts / n
        try:
            self._rk4(u, watched("G", model.G), watched("Q", model.Q), self.fault, n, h, 0.5 * h)
        except _Found as exc:
            found = exc
        except Exception:  # the failure was not in G or Q (the fault, or plain arithmetic)
            pass
        where = f"at t = {self.t:.2f} s"
        if found is not None and not isinstance(found.cause, OverflowError):
            return PlantModelError(f"plant {where}: {found.error}")
        if failure is not None and not isinstance(failure, OverflowError) and found is None:
            return failure  # not the model's doing: a bug, keep its traceback
        detail = f": {found.error}" if found is not None else ""
        return PlantDiverged(f"plant state diverged {where} (command u = {u:.4g}){detail}")

    def _rk4(self, u, G, Q, f, n, h, half) -> tuple[float, float]:
        x1, x2 = self.x1, self.x2
        base = self.k * n
        for j in range(n):
            t0 = (base + j) * h
            tm = t0 + half
            t1 = (base + j + 1) * h
            fm = f(tm)
            a1 = x2 + f(t0)
            b1 = G(x1, x2) + Q(x1, x2) * u
            y1, y2 = x1 + half * a1, x2 + half * b1
            a2 = y2 + fm
            b2 = G(y1, y2) + Q(y1, y2) * u
            y1, y2 = x1 + half * a2, x2 + half * b2
            a3 = y2 + fm
            b3 = G(y1, y2) + Q(y1, y2) * u
            y1, y2 = x1 + h * a3, x2 + h * b3
            a4 = y2 + f(t1)
            b4 = G(y1, y2) + Q(y1, y2) * u
            x1 += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            x2 += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        return x1, x2


def _is_finite(value: object) -> bool:
    try:
        return math.isfinite(value)  # type: ignore[arg-type]
    except TypeError:  # not a number
        return False
