"""The sum tree against brute force, and sampling in proportion to priority (chi-square)."""

from __future__ import annotations

import numpy as np
import pytest

from lwh.algos.sumtree import SumTree


def test_sums_minimums_and_find_match_brute_force():
    rng = np.random.default_rng(0)
    tree = SumTree(37)  # not a power of two
    prio = np.zeros(37)
    held = np.zeros(37, dtype=bool)  # slots given a priority so far
    for _ in range(20):
        idx = rng.integers(0, 37, 9)
        p = rng.uniform(0.0, 5.0, 9)
        tree.update(idx, p)
        for i, v in zip(idx, p, strict=True):
            prio[i] = v  # the last value wins, as in the tree
        held[idx] = True
        assert tree.total == pytest.approx(prio.sum())
        assert tree.min == prio[held].min()
        mass = rng.uniform(0, tree.total, 50)
        np.testing.assert_array_equal(tree.find(mass), np.searchsorted(np.cumsum(prio), mass, side="right"))
    np.testing.assert_allclose(tree.get(np.arange(37)), prio)


def test_samples_are_in_proportion_to_priority():
    rng = np.random.default_rng(1)
    prio = rng.uniform(0.1, 3.0, 50)
    prio[[3, 17]] = 0.0  # never drawn
    tree = SumTree(50)
    tree.update(np.arange(50), prio)
    draws = np.concatenate([tree.sample(256, rng) for _ in range(400)])
    counts = np.bincount(draws, minlength=50)
    assert counts[3] == counts[17] == 0
    expected = prio / prio.sum() * draws.size
    held = prio > 0
    chi2 = float((((counts - expected) ** 2)[held] / expected[held]).sum())
    # 48 categories: the 0.999 quantile of chi-square with 47 degrees of freedom is 82.72.
    assert chi2 < 82.72, chi2


def test_bad_updates_are_refused():
    tree = SumTree(4)
    with pytest.raises(IndexError, match=r"slot out of range \[0, 4\)"):
        tree.update(np.array([4]), np.array([1.0]))
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="all 0"):
        tree.sample(4, np.random.default_rng(0))


def test_several_trees_are_independent_trees():
    rng = np.random.default_rng(2)
    K, n = 3, 21
    many = SumTree(n, trees=K)
    ones = [SumTree(n) for _ in range(K)]
    for _ in range(10):
        idx = rng.integers(0, n, (K, 6))
        p = rng.uniform(0.0, 2.0, (K, 6))
        many.update(idx, p)
        for k, tree in enumerate(ones):
            tree.update(idx[k], p[k])
    np.testing.assert_array_equal(many.total, [t.total for t in ones])
    np.testing.assert_array_equal(many.min, [t.min for t in ones])
    np.testing.assert_array_equal(
        many.get(np.tile(np.arange(n), (K, 1))), [t.get(np.arange(n)) for t in ones]
    )
    # Tree k with its own generator draws what it draws alone.
    drawn = many.sample(16, [np.random.default_rng(k) for k in range(K)])
    for k, tree in enumerate(ones):
        np.testing.assert_array_equal(drawn[k], tree.sample(16, np.random.default_rng(k)))
    with pytest.raises(ValueError, match=r"must be \(3, B\)"):
        many.update(np.arange(4), np.ones(4))


def test_range_updates_match_index_updates():
    rng = np.random.default_rng(3)
    a, b = SumTree(50, trees=2), SumTree(50, trees=2)
    for lo, hi in [(0, 50), (7, 8), (13, 29), (31, 50), (0, 1)]:
        p = rng.uniform(0.0, 3.0, (2, hi - lo))
        a.update_range(lo, hi, p)
        b.update(np.tile(np.arange(lo, hi), (2, 1)), p)
        np.testing.assert_allclose(a.sums, b.sums, rtol=1e-12)
        np.testing.assert_array_equal(a.mins, b.mins)
    with pytest.raises(IndexError, match=r"slots \[40, 51\)"):
        a.update_range(40, 51, 1.0)


def test_sampling_never_lands_on_a_slot_without_priority():
    rng = np.random.default_rng(4)
    for trial in range(200):
        n = int(rng.integers(2, 300))
        prio = np.where(rng.random(n) < 0.7, 0.0, rng.uniform(1e-3, 1e3, n))
        prio[rng.integers(0, n)] = rng.uniform(0.1, 1.0)  # at least one held slot
        tree = SumTree(n)
        tree.update(np.arange(n), prio)
        drawn = tree.sample(64, rng)
        assert (tree.get(drawn) > 0).all(), trial
