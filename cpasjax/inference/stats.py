"""Statistics shared by the jobs: binomial confidence intervals of Monte Carlo fractions."""

from __future__ import annotations

import math

__all__ = ["Z_95", "wilson_interval"]

Z_95 = 1.959963984540054
"""Two-sided 95 % standard normal quantile."""


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion k / n (default 95 %; None for n = 0).

    Unlike the normal (Wald) interval it stays inside [0, 1] and keeps its coverage near
    k = 0 or k = n, which is where Monte Carlo failure and class fractions usually sit: 0 of
    100 gives [0, 0.037], not [0, 0]."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} outside 0..n = {n}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi
