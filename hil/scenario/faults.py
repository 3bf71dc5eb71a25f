"""Fault profiles f(t): the paper's piecewise profiles and composable pieces.

A profile is a sum of pieces, each active on its own half-open window
``start <= t < end``. The paper's eqs. (18) and (22) are built from the same pieces,
so there is one evaluation path for every profile.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from firmware_model.params import Field, ParamError, read_table

INF = math.inf


@dataclass(frozen=True)
class Piece:
    """One term of the fault: ``kind`` is constant, step, ramp, sine or chirp.

    * constant / step: ``value`` on the window (a step is a constant without end);
    * ramp: ``offset + slope * (t - start)``;
    * sine: ``offset + amplitude * sin(2 pi (t - start) / period + phase)``;
    * chirp: ``offset + amplitude * sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T)) + phase)``
      with ``tau = t - start`` and ``T = end - start``: the frequency (Hz) sweeps linearly
      from f0 at the start to f1 at the end, so one piece probes a whole band of fault
      rates (where an estimator of the fault's rate of change stops keeping up). A chirp
      needs a finite end: the sweep is defined over the piece.
    """

    kind: str
    start: float
    end: float
    value: float = 0.0
    slope: float = 0.0
    amplitude: float = 0.0
    period: float = 1.0
    phase: float = 0.0
    offset: float = 0.0
    f0: float = 0.0
    f1: float = 0.0

    def at(self, t: float) -> float:
        if t < self.start or t >= self.end:
            return 0.0
        if self.kind in ("constant", "step"):
            return self.value
        if self.kind == "ramp":
            return self.offset + self.slope * (t - self.start)
        if self.kind == "chirp":
            tau = t - self.start
            sweep = (self.f1 - self.f0) / (2.0 * (self.end - self.start))
            return self.offset + self.amplitude * math.sin(
                2.0 * math.pi * (self.f0 * tau + sweep * tau * tau) + self.phase
            )
        return self.offset + self.amplitude * math.sin(
            (t - self.start) * (2.0 * math.pi / self.period) + self.phase
        )


@dataclass(frozen=True)
class FaultProfile:
    """f(t) as a sum of pieces, with a name for tables and plots."""

    name: str
    pieces: tuple[Piece, ...]

    def __call__(self, t: float) -> float:
        # The plant's RK4 asks for f(t) three times per substep (~90,000 times in a 30 s
        # run): the window test inline skips the call of every piece not active at t. The
        # sum is the same to the bit: adding an inactive piece's 0.0 changes nothing.
        total = 0.0
        for piece in self.pieces:
            if piece.start <= t < piece.end:
                total += piece.at(t)
        return total

    def phases(self, duration: float) -> list[tuple[float, float]]:
        """Fault phases: the windows between consecutive piece boundaries within the run."""
        edges = {0.0, duration}
        for p in self.pieces:
            for e in (p.start, p.end):
                if 0.0 < e < duration:
                    edges.add(e)
        ordered = sorted(edges)
        return list(itertools.pairwise(ordered))


def paper_eq18() -> FaultProfile:
    """Eq. (18): 0 until 6 s, 0.5 until 12 s, then sin(2 pi (t - 12) / 8) until 20 s."""
    return FaultProfile(
        "paper_eq18",
        (
            Piece("constant", 6.0, 12.0, value=0.5),
            Piece("sine", 12.0, 20.0, amplitude=1.0, period=8.0),
        ),
    )


def paper_eq22() -> FaultProfile:
    """Eq. (22): 0 until 10 s, 2 until 20 s, then sin(2 pi (t - 20) / 10) until 30 s."""
    return FaultProfile(
        "paper_eq22",
        (
            Piece("constant", 10.0, 20.0, value=2.0),
            Piece("sine", 20.0, 30.0, amplitude=1.0, period=10.0),
        ),
    )


BUILTIN_PROFILES = {
    "none": lambda: FaultProfile("none", ()),
    "paper_eq18": paper_eq18,
    "paper_eq22": paper_eq22,
}

_TIME = "a number >= 0"
_PIECE_FIELDS: dict[str, dict[str, Field]] = {
    "constant": {
        "kind": Field("str"),
        "start": Field("float", lambda v: v >= 0, _TIME),
        "end": Field("float", lambda v: v > 0, "a number > start"),
        "value": Field("float"),
    },
    "step": {
        "kind": Field("str"),
        "start": Field("float", lambda v: v >= 0, _TIME),
        "value": Field("float"),
    },
    "ramp": {
        "kind": Field("str"),
        "start": Field("float", lambda v: v >= 0, _TIME),
        "end": Field("float", lambda v: v > 0, "a number > start"),
        "slope": Field("float"),
        "offset": Field("float", default=0.0),
    },
    "sine": {
        "kind": Field("str"),
        "start": Field("float", lambda v: v >= 0, _TIME),
        "end": Field("float", lambda v: v > 0, "a number > start"),
        "amplitude": Field("float"),
        "period": Field("float", lambda v: v > 0, "a number > 0"),
        "phase": Field("float", default=0.0),
        "offset": Field("float", default=0.0),
    },
    "chirp": {
        "kind": Field("str"),
        "start": Field("float", lambda v: v >= 0, _TIME),
        "end": Field("float", lambda v: v > 0, "a number > start"),
        "amplitude": Field("float"),
        "f0": Field("float", lambda v: v >= 0, "a frequency >= 0 (Hz)"),
        "f1": Field("float", lambda v: v >= 0, "a frequency >= 0 (Hz)"),
        "phase": Field("float", default=0.0),
        "offset": Field("float", default=0.0),
    },
}


def piece_from_table(table: Mapping[str, Any]) -> Piece:
    """One ``[[fault.pieces]]`` table; raises ``ParamError`` naming the bad key."""
    kind = table.get("kind")
    if not isinstance(kind, str) or kind not in _PIECE_FIELDS:  # a list is no name (and unhashable)
        raise ParamError("kind", f"one of {', '.join(_PIECE_FIELDS)}", kind)
    v = read_table(table, _PIECE_FIELDS[kind])
    end = v.get("end", INF)
    if end <= v["start"]:
        raise ParamError("end", f"a number > start ({v['start']})", end)
    return Piece(**{**v, "end": end})


def profile_from_table(table: Mapping[str, Any]) -> FaultProfile:
    """A ``[fault]`` table: either ``profile = "<builtin>"`` or a list of ``pieces``."""
    unknown = set(table) - {"profile", "pieces"}
    if unknown:
        raise ParamError(sorted(unknown)[0], "one of profile, pieces", problem="unknown")
    if "profile" in table and "pieces" in table:
        raise ParamError("profile", "either 'profile' or 'pieces', not both", table["profile"])
    if "profile" in table:
        name = table["profile"]
        if not isinstance(name, str) or name not in BUILTIN_PROFILES:  # a list is no name (and unhashable)
            raise ParamError("profile", f"one of {', '.join(BUILTIN_PROFILES)}", name)
        return BUILTIN_PROFILES[name]()
    if "pieces" not in table:
        raise ParamError("profile", "a built-in profile name or [[fault.pieces]] tables", problem="missing")
    pieces = table["pieces"]
    if not isinstance(pieces, Sequence) or isinstance(pieces, str):
        raise ParamError("pieces", "an array of tables [[fault.pieces]]", pieces)
    built = []
    for i, piece in enumerate(pieces):
        if not isinstance(piece, Mapping):
            raise ParamError(f"pieces[{i}]", "a table", piece)
        try:
            built.append(piece_from_table(piece))
        except ParamError as exc:
            raise ParamError(f"pieces[{i}].{exc.key}", exc.expected, exc.got, exc.problem) from None
    return FaultProfile("custom", tuple(built))
