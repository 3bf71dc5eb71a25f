"""The controllers exactly as firmware runs them.

Fixed sample period, explicit immutable state kept apart from parameters, plain
IEEE-754 double arithmetic, no I/O, no clock, and no dependency on ``hil``.

    >>> from firmware_model import Anneftcs, AnneftcsParams, SYSTEM_21
    >>> ctrl = Anneftcs(AnneftcsParams.from_table(table, ts=0.01, model=SYSTEM_21))
    >>> u = ctrl.step(x1, x2)           # once per sample period
    >>> saved = ctrl.state              # immutable snapshot
    >>> ctrl.state = saved              # restore; continues bit-identically

``step`` raises ``ModelError`` (a ``ValueError``), leaving the state as it was, when the
nominal model's G or Q raises, G is not finite, or Q is zero or not finite.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from firmware_model.anneftcs import Anneftcs, AnneftcsParams, AnneftcsState
from firmware_model.diagnostics import Diagnostics
from firmware_model.ismc import Ismc, IsmcParams, IsmcState
from firmware_model.params import ParamError
from firmware_model.plant_models import BUILTIN_MODELS, SYSTEM_17, SYSTEM_21, ModelError, NominalModel

Controller = Anneftcs | Ismc
CONTROLLERS = ("anneftcs", "ismc")


def make_controller(name: str, table: Mapping[str, Any], ts: float, model: NominalModel) -> Controller:
    """Build the controller called ``name`` from its parameter table."""
    if name == "anneftcs":
        return Anneftcs(AnneftcsParams.from_table(table, ts, model))
    if name == "ismc":
        return Ismc(IsmcParams.from_table(table, ts, model))
    raise ParamError("controller", f"one of {', '.join(CONTROLLERS)}", name)


__all__ = [
    "BUILTIN_MODELS",
    "CONTROLLERS",
    "SYSTEM_17",
    "SYSTEM_21",
    "Anneftcs",
    "AnneftcsParams",
    "AnneftcsState",
    "Controller",
    "Diagnostics",
    "Ismc",
    "IsmcParams",
    "IsmcState",
    "ModelError",
    "NominalModel",
    "ParamError",
    "make_controller",
]
