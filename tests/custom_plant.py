"""A user's own nominal model, importable by dotted path from a scenario file."""

from __future__ import annotations

from firmware_model import NominalModel


def G(x1: float, x2: float) -> float:
    return -4.0 * x1 - 2.0 * x2


def Q(x1: float, x2: float) -> float:
    return 2.0


MODEL = NominalModel("custom_linear", G, Q)


def make_model() -> NominalModel:
    return MODEL
