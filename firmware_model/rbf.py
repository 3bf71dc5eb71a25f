"""Gaussian RBF layer of eqs. (3), (4) and (9), as fixed-size scalar arithmetic.

Plain Python floats (IEEE-754 doubles) and ``math.exp`` are used rather than numpy:
for p = 10 nodes the scalar loop is as fast as a vectorised call, and it is the
arithmetic a C firmware would perform, in the same order, on every run.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

#: Most centres a layer may have. Every cycle evaluates one Gaussian per centre (~0.6 us each
#: in this model), so 1000 centres take ~0.6 ms of a cycle, still well inside the paper's
#: Ts = 10 ms in real time; the paper uses 10, and centres spaced on one diagonal add nothing
#: past a few hundred. Without a bound a mistyped count (99999999999) builds centres until
#: memory runs out.
MAX_CENTRES = 1000


@dataclass(frozen=True)
class RbfLayout:
    """Centres and widths in the scaled input space (the unit box).

    ``z_min``/``z_max`` define the linear scaling of Sec. 5.2.1,
    ``z_scaled = (z - z_min) / (z_max - z_min)``; the ``p`` centres lie evenly spaced
    on the diagonal of the unit box, i.e. evenly between ``z_min`` and ``z_max``.
    """

    z_min: tuple[float, ...]
    z_max: tuple[float, ...]
    centres: tuple[tuple[float, ...], ...]
    inv_sigma2: tuple[float, ...]

    @classmethod
    def evenly_spaced(
        cls, z_min: tuple[float, ...], z_max: tuple[float, ...], n_centres: int, sigma: float
    ) -> RbfLayout:
        if len(z_min) != len(z_max):
            raise ValueError(f"z_min has {len(z_min)} entries but z_max has {len(z_max)}")
        if any(hi <= lo for lo, hi in zip(z_min, z_max)):
            raise ValueError(f"z_max {z_max} must exceed z_min {z_min} in every entry")
        if not 1 <= n_centres <= MAX_CENTRES:
            raise ValueError(f"need 1 to {MAX_CENTRES} centres (MAX_CENTRES), got {n_centres}")
        if not sigma > 0.0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        q = len(z_min)
        levels = [0.5] if n_centres == 1 else [i / (n_centres - 1) for i in range(n_centres)]
        centres = tuple(tuple(level for _ in range(q)) for level in levels)
        return cls(
            tuple(float(v) for v in z_min),
            tuple(float(v) for v in z_max),
            centres,
            tuple(1.0 / (sigma * sigma) for _ in range(n_centres)),
        )

    @property
    def size(self) -> int:
        return len(self.centres)

    def scale(self, z: tuple[float, ...]) -> tuple[float, ...]:
        return tuple((v - lo) / (hi - lo) for v, lo, hi in zip(z, self.z_min, self.z_max))

    def basis(self, z: tuple[float, ...]) -> list[float]:
        """phi(z) of eq. (4) for an unscaled input ``z``."""
        zs = self.scale(z)
        exp = math.exp
        if len(zs) == 3:
            # The network input of eq. (23) is 3-D: unrolled, with the very same operations
            # in the same order as the general loop below (so the same bits), 2x faster.
            a0, a1, a2 = zs
            out = []
            for (c0, c1, c2), inv_s2 in zip(self.centres, self.inv_sigma2):
                d0, d1, d2 = a0 - c0, a1 - c1, a2 - c2
                out.append(exp(-(d0 * d0 + d1 * d1 + d2 * d2) * inv_s2))
            return out
        out = []
        for centre, inv_s2 in zip(self.centres, self.inv_sigma2):
            d2 = 0.0
            for a, c in zip(zs, centre):
                d = a - c
                d2 += d * d
            out.append(exp(-d2 * inv_s2))
        return out


def initial_weights(n: int, seed: int, high: float = 0.001) -> tuple[float, ...]:
    """Weights uniform in [0, high) from a seeded Mersenne Twister (Sec. 5.2.2).

    ``random.Random`` is specified bit-for-bit across platforms and Python versions
    for ``random()``, so a seed always yields the same initial weights.
    """
    rng = random.Random(seed)
    return tuple(rng.random() * high for _ in range(n))
