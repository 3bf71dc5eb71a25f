"""Sign functions: the true sign of eq. (11) and the boundary-layer sign of eq. (24)."""

from __future__ import annotations


def true_sign(s: float, delta: float = 0.0) -> float:
    """Eq. (11): 1, 0 or -1. ``delta`` is accepted and ignored so both share a signature."""
    if s > 0.0:
        return 1.0
    if s < 0.0:
        return -1.0
    return 0.0


def smooth_sign(s: float, delta: float) -> float:
    """Eq. (24): s / (|s| + delta), continuous, avoids chattering."""
    return s / (abs(s) + delta)


SIGN_FUNCTIONS = {"smooth": smooth_sign, "true": true_sign}
