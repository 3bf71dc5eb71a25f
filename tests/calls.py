"""The cost of code in calls, counted: a figure no pause of the machine moves (a timed cost is
a benchmark's, in benchmarks/). ``calls(fn)`` is how many Python and C functions ``fn()``
called, in this thread, itself not counted."""

from __future__ import annotations

import sys
from collections.abc import Callable
from types import FrameType
from typing import Any


def calls(fn: Callable[[], object]) -> int:
    n = 0

    def profile(frame: FrameType, event: str, arg: Any) -> None:
        nonlocal n
        if event in ("call", "c_call"):
            n += 1

    sys.setprofile(profile)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return n - 2  # fn's own call and sys.setprofile(None)'s
