"""A user's own nominal model, importable by dotted path from a scenario file."""

from __future__ import annotations

import math

from firmware_model import NominalModel


def G(x1: float, x2: float) -> float:
    return -4.0 * x1 - 2.0 * x2


def Q(x1: float, x2: float) -> float:
    return 2.0


MODEL = NominalModel("custom_linear", G, Q)


def make_model() -> NominalModel:
    return MODEL


# Models with a mistake, for the one-line error tests (tests/test_cli_errors.py).


def G_raises(x1: float, x2: float) -> float:
    raise RuntimeError("drift table not loaded")


def Q_zero_near_origin(x1: float, x2: float) -> float:
    """An input gain that vanishes for |x1| < 0.5: the controllers cannot divide by it there."""
    return 2.0 if abs(x1) >= 0.5 else 0.0


def G_nan(x1: float, x2: float) -> float:
    return math.nan


MODEL_Q_ZERO = NominalModel("custom_q_zero", G, Q_zero_near_origin)
MODEL_G_RAISES = NominalModel("custom_g_raises", G_raises, Q)
