"""Success-rate statistics: the Wilson score interval of a binomial proportion, and paired
differences between variants with a two-level (seeds, episodes) bootstrap interval."""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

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


#: z-values of a two-sided 5% test with 80% power: the smallest detectable difference is
#: (z_0.975 + z_0.8) standard errors.
_Z_ALPHA, _Z_POWER = NormalDist().inv_cdf(0.975), NormalDist().inv_cdf(0.8)


@dataclass(frozen=True)
class PairedDifference:
    """Difference in success rate between two variants evaluated on the same episodes.

    Attributes:
        diff: mean of (success_a - success_b) over every (seed, episode), in [-1, 1].
        low, high: the 95% interval of a two-level bootstrap (seeds, then episodes within each
            drawn seed, the same draws for both variants: the pairing is kept).
        se: the bootstrap standard error.
        detectable: the smallest true difference a two-sided 5% test of this design finds with
            80% power, (z_0.975 + z_0.8) * se.
        n_seeds, n_episodes: the design (training seeds x episodes per seed).
    """

    diff: float
    low: float
    high: float
    se: float
    detectable: float
    n_seeds: int
    n_episodes: int


def _as_outcomes(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.size == 0:
        raise GeoPropError(f"{name} must be (seeds, episodes) outcomes, got shape {a.shape}")
    if not np.isin(a, (0.0, 1.0)).all():
        raise GeoPropError(f"{name} must hold successes as 0/1 or booleans")
    return a


def paired_difference(success_a: Any, success_b: Any, n_boot: int = 10_000, seed: int = 0) -> PairedDifference:
    """Success of variant a minus variant b on paired episodes, with a bootstrap interval.

    Args:
        success_a, success_b: (seeds, episodes) 0/1 outcomes; row s of both is training seed s,
            column e of both the same evaluation episode (same env seed).
        n_boot: bootstrap replicates; seed: their random generator's seed (reproducible).

    The two-level bootstrap draws seeds with replacement, then episodes with replacement within
    each drawn seed, so the interval carries both the training-seed and the episode variance.
    """
    a, b = _as_outcomes(success_a, "success_a"), _as_outcomes(success_b, "success_b")
    if a.shape != b.shape:
        raise GeoPropError(f"paired outcomes need equal shapes, got {a.shape} and {b.shape}")
    return _bootstrap([a - b], n_boot, seed)


def pooled_difference(pairs: list[tuple[Any, Any]], n_boot: int = 10_000, seed: int = 0) -> PairedDifference:
    """The mean over tasks of paired differences (each task weighted equally), with the same
    two-level bootstrap run independently within every task."""
    if not pairs:
        raise GeoPropError("a pooled difference needs at least one task")
    deltas = []
    for i, (a, b) in enumerate(pairs):
        a, b = _as_outcomes(a, f"task {i} success_a"), _as_outcomes(b, f"task {i} success_b")
        if a.shape != b.shape:
            raise GeoPropError(f"task {i}: paired outcomes need equal shapes, got {a.shape} and {b.shape}")
        deltas.append(a - b)
    return _bootstrap(deltas, n_boot, seed)


def _bootstrap(deltas: list[np.ndarray], n_boot: int, seed: int) -> PairedDifference:
    """Mean over tasks of the mean paired difference, and its two-level bootstrap."""
    if n_boot < 100:
        raise GeoPropError(f"n_boot must be >= 100, got {n_boot}")
    rng = np.random.default_rng(seed)
    point = float(np.mean([d.mean() for d in deltas]))
    replicates = np.zeros(n_boot)
    for d in deltas:
        S, E = d.shape
        seeds = rng.integers(0, S, size=(n_boot, S))
        episodes = rng.integers(0, E, size=(n_boot, S, E))
        replicates += d[seeds[..., None], episodes].mean(axis=(1, 2))
    replicates /= len(deltas)
    low, high = np.percentile(replicates, [2.5, 97.5])
    se = float(replicates.std(ddof=1))
    return PairedDifference(
        point,
        float(low),
        float(high),
        se,
        (_Z_ALPHA + _Z_POWER) * se,
        int(max(d.shape[0] for d in deltas)),
        int(max(d.shape[1] for d in deltas)),
    )
