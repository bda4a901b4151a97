"""Statistics across seeds against hand computations and exact enumerations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import trim_mean

from analysis import stats


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9, 13])
def test_iqm_is_scipys_quarter_trimmed_mean(n):
    x = np.random.default_rng(n).random(n)
    assert stats.iqm(x) == pytest.approx(trim_mean(x, 0.25))


def test_iqm_drops_a_quarter_at_each_end():
    assert stats.iqm(np.array([0.0, 10.0, 20.0, 1000.0])) == 15.0  # mean of the middle two
    assert stats.iqm(np.array([0.9, 0.8, 1.0])) == pytest.approx(0.9)  # three seeds: the mean


def _exact_percentiles(x, q):
    """Quantiles of the mean over all n^n equally likely ordered resamples."""
    means = np.array([np.mean(c) for c in itertools.product(x, repeat=len(x))])
    return np.quantile(means, q)


@pytest.mark.parametrize("seeds", [[0.9, 0.8, 1.0], [0.0, 0.0, 1.0], [0.1, 0.4, 0.5, 0.9], [0.2, 0.7]])
def test_bootstrap_matches_the_exact_resampling_distribution(seeds):
    x = np.array(seeds)
    low, high = stats.bootstrap_ci(x)
    exact_low, exact_high = _exact_percentiles(x, [0.025, 0.975])
    # 10,000 resamples: within one support step of the exact percentiles
    step = np.min(np.diff(np.unique(x))) / len(x)
    assert abs(low - exact_low) <= step + 1e-12 and abs(high - exact_high) <= step + 1e-12
    assert x.min() <= low <= x.mean() <= high <= x.max()


def test_bootstrap_is_fixed_by_its_seed_and_needs_two_seeds():
    x = np.random.default_rng(3).random(9)
    assert stats.bootstrap_ci(x) == stats.bootstrap_ci(x)
    assert stats.bootstrap_ci(x, seed=1) != stats.bootstrap_ci(x)
    assert all(np.isnan(stats.bootstrap_ci(np.array([0.5]))))
    assert stats.bootstrap_ci(np.array([0.3, 0.3, 0.3])) == (0.3, 0.3)


def test_curve_intervals_use_the_seeds_present_at_each_step():
    values = np.array([[0.0, 0.5, 1.0], [0.0, 0.7, np.nan], [0.0, 0.9, np.nan]])  # (S=3, E=3)
    s = stats.curve_summary(values)
    assert list(s["n"]) == [3, 3, 1]
    assert s["mean"] == pytest.approx([0.0, 0.7, 1.0])
    low, high = stats.bootstrap_ci(values[:, 1])
    assert (s["low"][1], s["high"][1]) == (low, high)
    assert np.isnan(s["low"][2])  # one seed: no interval
    assert s["low"][0] == s["high"][0] == 0.0


def test_summarise():
    s = stats.summarise(np.array([0.9, 0.8, 1.0]))
    assert s == pytest.approx({"n": 3, "mean": 0.9, "iqm": 0.9, "low": 0.8, "high": 1.0})


def test_probability_of_improvement_counts_ties_half():
    x, y = np.array([0.9, 0.8, 1.0]), np.array([0.5, 0.8, 0.9])
    # pairs: 0.9 > 0.5, 0.9 > 0.8, 0.9 = 0.9; 0.8 > 0.5, 0.8 = 0.8, 0.8 < 0.9; 1.0 > all three
    assert stats.probability_of_improvement(x, y) == pytest.approx(7 / 9)
    assert stats.probability_of_improvement(y, x) == pytest.approx(2 / 9)
    assert stats.probability_of_improvement(x, x) == 0.5
    low, high = stats.probability_of_improvement_ci(x, y)
    assert 0.0 <= low <= 7 / 9 <= high <= 1.0
    assert np.isnan(stats.probability_of_improvement(x, np.array([])))
