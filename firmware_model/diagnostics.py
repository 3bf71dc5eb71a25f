"""What a controller step exposes besides its command: the internal signals of eq. (10)."""

from __future__ import annotations

from typing import NamedTuple


class Diagnostics(NamedTuple):
    """Internal signals of the last step, for logs and tests (zeros before the first step).

    A controller without a fault estimator (ISMC) reports ``fhat`` and
    ``fault_estimate`` as 0 so that logs and tables keep one layout.
    """

    s: float = 0.0
    fhat: float = 0.0
    fault_estimate: float = 0.0
    u1: float = 0.0
    u2: float = 0.0
    u: float = 0.0
    saturated: bool = False
