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
    divide by it every step.
    """

    name: str
    G: StateFn
    Q: StateFn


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
