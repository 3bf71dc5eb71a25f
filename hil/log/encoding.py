"""A log record as the recorder writes it: JSON, with no NaN or infinity (Foxglove's
``JSON.parse`` refuses the whole message) and, in a record with a schema, no null (each field
has one type: a field without a finite value is left out). Used by the writer only."""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Mapping
from typing import Any


def _jsonable(o: Any) -> Any:
    """``default`` hook of the encoder: numpy values, bytes, sets, paths, anything else."""
    for attr in ("tolist", "item"):  # numpy arrays and scalars
        fn = getattr(o, attr, None)
        if callable(fn):
            with contextlib.suppress(Exception):  # not convertible: try the next way
                return fn()
    if isinstance(o, bytes | bytearray | memoryview):
        return bytes(o).hex()
    if isinstance(o, set | frozenset | tuple):
        return list(o)
    return str(o)


def _finite(o: Any, strict: bool, depth: int = 0) -> Any:
    """Copy of ``o`` with NaN/inf replaced by None. ``strict`` (a record with a schema): a
    mapping's None or non-finite values are left out, as a schema types each field with one
    type (no "null") so a field without a finite value must be absent; inside a list a
    position cannot be left out, None stays there. Not strict: the free-form summary, which
    may hold null."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if o is None or isinstance(o, str | int):
        return o
    if depth > 50:
        return str(o)
    if isinstance(o, Mapping):
        items = ((str(k), _finite(v, strict, depth + 1)) for k, v in o.items())
        return {k: v for k, v in items if v is not None or not strict}
    if isinstance(o, list | tuple | set | frozenset):
        return [_finite(v, strict, depth + 1) for v in o]
    converted = _jsonable(o)
    return converted if isinstance(converted, str) else _finite(converted, strict, depth + 1)


_fast_encode = json.JSONEncoder(allow_nan=False, separators=(",", ":"), default=_jsonable).encode
_safe_encode = json.JSONEncoder(allow_nan=False, separators=(",", ":"), default=str).encode


def encode_json(rec: Any, strict: bool = True) -> bytes:
    """JSON of ``rec`` by the standard library; ``strict``: None already left out by the
    caller, non-finite too here."""
    try:
        return _fast_encode(rec).encode()
    except (ValueError, TypeError, RecursionError):  # NaN/inf somewhere, or odd objects
        return _safe_encode(_finite(rec, strict)).encode()


try:
    import orjson
except ImportError:  # pragma: no cover - a dependency of hil; the standard library does the same
    orjson = None  # type: ignore[assignment]


def encode_record(rec: Any, strict: bool = True) -> bytes:
    """JSON of ``rec``: orjson (native, 5-8x faster: 1.7 against 11 us for a cycle record),
    the standard library for every record orjson would write otherwise.

    orjson writes NaN and infinity as ``null`` where the schemas need the field left out
    (``_finite``), so any output holding ``null`` (a NaN, a None, or the word inside a
    string: rare, and then merely slower) is encoded again the standard way; so is whatever
    orjson refuses (non-string keys, integers beyond 64 bits). The values are the same either
    way (floats in their shortest round-trip form); only the spelling may differ (``1e-7``
    for ``1e-07``, UTF-8 for ``\\u`` escapes), which no JSON reader sees.
    """
    if orjson is not None:
        try:
            data = orjson.dumps(rec, default=_jsonable)
        except (TypeError, ValueError):  # orjson.JSONEncodeError is a TypeError
            return encode_json(rec, strict)
        if b"null" not in data:
            return data
    return encode_json(rec, strict)
