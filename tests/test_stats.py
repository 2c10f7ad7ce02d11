"""Paired differences between variants: the two-level bootstrap's interval covers the truth as
often as it says, carries the seed variance, and gains from the pairing."""

from __future__ import annotations

import numpy as np
import pytest

from geoprop_fk.evaluation import paired_difference, pooled_difference
from geoprop_fk.exceptions import GeoPropError


def test_degenerate_outcomes_give_exact_differences() -> None:
    ones, zeros = np.ones((3, 50), bool), np.zeros((3, 50), bool)
    d = paired_difference(ones, zeros, n_boot=200)
    assert (d.diff, d.low, d.high, d.se) == (1.0, 1.0, 1.0, 0.0)
    same = np.random.default_rng(0).random((3, 50)) < 0.4
    d = paired_difference(same, same, n_boot=200)
    assert (d.diff, d.low, d.high) == (0.0, 0.0, 0.0)
    assert (d.n_seeds, d.n_episodes) == (3, 50)


def test_interval_covers_the_true_difference_about_95_percent_of_the_time() -> None:
    """Seeds differ in skill (a seed effect shared by both variants) and episodes differ in
    difficulty; 300 simulated studies of 3 seeds x 50 episodes."""
    rng = np.random.default_rng(1)
    true_a, true_b = 0.5, 0.3
    covered, widths = 0, []
    for study in range(300):
        seed_effect = rng.normal(0, 0.08, size=(3, 1))
        a = rng.random((3, 50)) < np.clip(true_a + seed_effect, 0, 1)
        b = rng.random((3, 50)) < np.clip(true_b + seed_effect, 0, 1)
        d = paired_difference(a, b, n_boot=400, seed=study)
        covered += d.low <= true_a - true_b <= d.high
        widths.append(d.high - d.low)
    assert 0.88 <= covered / 300 <= 0.99, covered
    # 150 episodes a side: about 2 x 1.96 x sqrt((0.25 + 0.21) / 150) = 0.22 wide
    assert 0.15 < np.median(widths) < 0.30


def test_seed_variance_widens_the_interval() -> None:
    rng = np.random.default_rng(2)
    # variant a is good on seed 0 and bad on the others: the difference depends on the seed
    a = np.stack([rng.random(50) < p for p in (0.9, 0.2, 0.2)])
    b = np.stack([rng.random(50) < p for p in (0.3, 0.3, 0.3)])
    two_level = paired_difference(a, b, n_boot=2000)
    episodes_only = paired_difference(a.reshape(1, -1), b.reshape(1, -1), n_boot=2000)
    assert two_level.diff == pytest.approx(episodes_only.diff)
    assert two_level.high - two_level.low > 1.5 * (episodes_only.high - episodes_only.low)


def test_pairing_narrows_the_interval_and_detectable_difference() -> None:
    """Episodes that are easy for both variants (shared difficulty) cancel in the paired
    difference; shuffling b's episodes breaks the pairing and the interval widens."""
    rng = np.random.default_rng(3)
    easy = rng.random((3, 50)) < 0.5
    a = easy | (rng.random((3, 50)) < 0.15)
    b = easy & (rng.random((3, 50)) < 0.85)
    paired = paired_difference(a, b, n_boot=2000)
    unpaired = paired_difference(a, rng.permuted(b, axis=1), n_boot=2000)
    assert paired.diff == pytest.approx(unpaired.diff)
    assert paired.se < 0.7 * unpaired.se and paired.detectable == pytest.approx(2.8016 * paired.se, rel=1e-3)


def test_pooled_difference_weights_tasks_equally() -> None:
    rng = np.random.default_rng(4)
    t1 = (np.ones((3, 50), bool), np.zeros((3, 50), bool))  # +1
    t2 = (rng.random((3, 50)) < 0.3, rng.random((3, 50)) < 0.3)
    pooled = pooled_difference([t1, t2], n_boot=1000)
    assert pooled.diff == pytest.approx((1.0 + (t2[0].mean() - t2[1].mean())) / 2)
    assert pooled.low < pooled.diff < pooled.high


def test_bad_outcomes_are_refused() -> None:
    with pytest.raises(GeoPropError, match=r"paired outcomes need equal shapes, got \(3, 50\) and \(2, 50\)"):
        paired_difference(np.zeros((3, 50)), np.zeros((2, 50)))
    with pytest.raises(GeoPropError, match="0/1 or booleans"):
        paired_difference(np.full((1, 4), 0.5), np.zeros((1, 4)))
    with pytest.raises(GeoPropError, match="n_boot must be >= 100"):
        paired_difference(np.zeros((1, 4)), np.zeros((1, 4)), n_boot=10)
    with pytest.raises(GeoPropError, match="at least one task"):
        pooled_difference([])
