"""Nominal plant models of the class (1) of the paper.

    x1' = x2 + f(t)
    x2' = G(x) + Q(x) u

The controllers only ever see ``G`` and ``Q``: the nominal model a real ECU would
carry. The fault ``f`` is unknown to them by construction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

StateFn = Callable[[float, float], float]


@dataclass(frozen=True)
class NominalModel:
    """The known part of the plant: drift ``G(x1, x2)`` and input gain ``Q(x1, x2)``.

    ``Q`` must be invertible (non-zero) on the operating region; the controllers
    divide by it every step, and raise ``ModelError`` where it is not.
    """

    name: str
    G: StateFn
    Q: StateFn


class ModelError(ValueError):
    """The nominal model cannot be used at this state: G or Q raised, or gave an unusable value.

    The controllers raise it from ``step`` before they change any state, so a caller can
    go to its safe state with the controller as it was. ``function`` is ``'G'`` or
    ``'Q'``; the message names the model, the function, x1, x2 and the cause, e.g.
    ``model 'custom': Q(0.5, -1.2) = 0.0: the input gain must be non-zero``.
    """

    def __init__(self, model: str, function: str, x1: object, x2: object, cause: str):
        self.model = model
        self.function = function
        self.x1 = x1
        self.x2 = x2
        self.cause = cause
        super().__init__(f"model '{model}': {function}({_show(x1)}, {_show(x2)}) {cause}")

    def __reduce__(self) -> tuple[type, tuple[object, ...]]:  # picklable despite its own __init__
        return (type(self), (self.model, self.function, self.x1, self.x2, self.cause))

    @classmethod
    def raised(
        cls, model: NominalModel, function: str, x1: object, x2: object, exc: BaseException
    ) -> ModelError:
        """``function`` raised ``exc`` at (x1, x2)."""
        first = str(exc).strip().splitlines()
        cause = f"raised {type(exc).__name__}" + (f": {first[0]}" if first else "")
        return cls(model.name, function, x1, x2, cause)

    @classmethod
    def not_finite(
        cls, model: NominalModel, function: str, x1: object, x2: object, value: object
    ) -> ModelError:
        """``function`` returned ``value``, which is not a finite number."""
        what = {"G": "the drift", "Q": "the input gain"}.get(function, "the value")
        return cls(model.name, function, x1, x2, f"= {_show(value)}: {what} must be a finite number")

    @classmethod
    def unusable(cls, model: NominalModel, x1: object, x2: object, g: object, q: object) -> ModelError:
        """G(x) = g or Q(x) = q cannot be used; the first bad one is named.

        Called only after the controllers' one-line test of g and q has failed, so it may
        take its time.
        """
        if not _finite(g):
            return cls.not_finite(model, "G", x1, x2, g)
        if not _finite(q):
            return cls.not_finite(model, "Q", x1, x2, q)
        if q == 0:
            return cls(model.name, "Q", x1, x2, f"= {_show(q)}: the input gain must be non-zero")
        # Only a number type with its own odd arithmetic gets here.
        return cls(model.name, "Q", x1, x2, f"= {_show(q)} with G = {_show(g)}: not usable as numbers")


def _as_float(v: object) -> float | None:
    """``v`` as a float if it is a number of any float-like type (numpy's included), else None."""
    if isinstance(v, (str, bytes, bool)):
        return None
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def _finite(v: object) -> bool:
    f = _as_float(v)
    return f is not None and math.isfinite(f)


def _show(v: object) -> str:
    """Numbers at full precision (numpy's repr would add its type's name), anything else as repr."""
    f = _as_float(v)
    return repr(v) if f is None else repr(f)


def _g17(x1: float, x2: float) -> float:
    return -2.0 * x1 - x2 + math.exp(x1)


def _g21(x1: float, x2: float) -> float:
    return -x1 - 3.0 * x2 + math.exp(0.8 * x1)


def _unit_gain(x1: float, x2: float) -> float:
    return 1.0


#: System (17): x2' = -2 x1 - x2 + e^x1 + u (Yang et al. 2013, paper Sec. 5.1).
SYSTEM_17 = NominalModel("system17", _g17, _unit_gain)
#: System (21): x2' = -x1 - 3 x2 + e^(0.8 x1) + u (paper Sec. 5.2).
SYSTEM_21 = NominalModel("system21", _g21, _unit_gain)

BUILTIN_MODELS: dict[str, NominalModel] = {m.name: m for m in (SYSTEM_17, SYSTEM_21)}
