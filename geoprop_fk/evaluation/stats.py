"""Success-rate statistics: the Wilson score interval of a binomial proportion."""

from __future__ import annotations

import math
from statistics import NormalDist

from ..exceptions import GeoPropError


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) of ``successes`` out of ``n`` trials, in [0, 1].

    Unlike the normal ("Wald") interval it stays inside [0, 1] and is not empty at 0/n or n/n
    (Wilson 1927; statsmodels' ``proportion_confint(method="wilson")``).
    """
    if n < 1:
        raise GeoPropError(f"a success interval needs n >= 1 episodes, got n={n}")
    if not 0 <= successes <= n:
        raise GeoPropError(f"successes must be in [0, n={n}], got {successes}")
    if not 0.0 < confidence < 1.0:
        raise GeoPropError(f"confidence must be in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    # 0/n and n/n: the closed form gives exactly 0 and 1 up to rounding.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high
