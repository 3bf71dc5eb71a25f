"""Reading a controller's parameter table (the TOML ``[controller.*]`` table) strictly.

Every key is known, typed and range-checked here, once, so that the firmware model
and the configuration loader refuse exactly the same things.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


class ParamError(ValueError):
    """A parameter is unknown, missing, of the wrong type or out of range.

    ``key`` names the offending entry, ``expected`` says what would be accepted.
    """

    def __init__(self, key: str, expected: str, got: object = None, problem: str = "bad"):
        self.key = key
        self.expected = expected
        self.got = got
        self.problem = problem
        if problem == "missing":
            msg = f"missing value for '{key}': expected {expected}"
        elif problem == "unknown":
            msg = f"unknown key '{key}': expected {expected}"
        else:
            msg = f"bad value for '{key}': expected {expected}, got {got!r}"
        super().__init__(msg)


@dataclass(frozen=True)
class Field:
    """One accepted key: how to convert it, what range is allowed, and its default."""

    kind: str  # "float", "int", "bool", "str", "vector", "optional_float", "table"
    check: Callable[[Any], bool] | None = None
    expected: str = ""
    default: Any = ...  # Ellipsis means required
    length: int | None = None  # for vectors


def positive(v: float) -> bool:
    return v > 0.0


def non_negative(v: float) -> bool:
    return v >= 0.0


def _convert(key: str, f: Field, value: Any) -> Any:
    desc = f.expected or f.kind
    if f.kind in ("float", "optional_float"):
        if f.kind == "optional_float" and value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(key, desc, value)
        out: Any = float(value)
        if not math.isfinite(out):
            raise ParamError(key, desc, value)
    elif f.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(key, desc, value)
        out = value
    elif f.kind == "bool":
        if not isinstance(value, bool):
            raise ParamError(key, desc, value)
        out = value
    elif f.kind == "str":
        if not isinstance(value, str):
            raise ParamError(key, desc, value)
        out = value
    elif f.kind == "table":
        if not isinstance(value, Mapping):
            raise ParamError(key, desc, value)
        return dict(value)
    elif f.kind == "vector":
        if not isinstance(value, (list, tuple)) or (f.length is not None and len(value) != f.length):
            raise ParamError(key, desc, value)
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise ParamError(key, desc, value)
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise ParamError(key, desc, value)
        return out
    else:  # pragma: no cover - programming error
        raise AssertionError(f.kind)
    if f.check is not None and out is not None and not f.check(out):
        raise ParamError(key, desc, value)
    return out


def read_table(table: Mapping[str, Any], fields: Mapping[str, Field]) -> dict[str, Any]:
    """Validate ``table`` against ``fields``; return converted values with defaults filled."""
    for key in table:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ParamError(key, f"one of {known}", problem="unknown")
    out: dict[str, Any] = {}
    for key, f in fields.items():
        if key in table:
            out[key] = _convert(key, f, table[key])
        elif f.default is ...:
            raise ParamError(key, f.expected or f.kind, problem="missing")
        else:
            out[key] = f.default
    return out
