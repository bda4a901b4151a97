"""Compute: statistics across seeds, as pure numpy functions.

Intervals are percentile bootstrap intervals over seeds: ``N_RESAMPLES`` resamples of the
seeds with replacement, drawn from ``np.random.default_rng(SEED)`` afresh in every call (so a
number does not depend on what was computed before it), and the 2.5th and 97.5th percentiles
of the resampled statistic (``CONFIDENCE`` = 0.95). With three seeds such an interval is
coarse: it can only take values of the 3^3 = 27 resamples. Fewer than two seeds give no
interval (NaN).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

N_RESAMPLES = 10_000
SEED = 0
CONFIDENCE = 0.95

Statistic = Callable[[np.ndarray], np.ndarray]


def mean(x: np.ndarray) -> np.ndarray:
    """Mean over axis -1. ``x``: (..., S) -> (...)."""
    return np.mean(x, axis=-1)


def iqm(x: np.ndarray) -> np.ndarray:
    """Interquartile mean over axis -1: the mean of the values left after dropping
    floor(S / 4) from each end (``scipy.stats.trim_mean(x, 0.25)``; rliable's IQM). With
    S < 4 seeds nothing is dropped and it equals the mean. ``x``: (..., S) -> (...)."""
    x = np.sort(np.asarray(x, dtype=float), axis=-1)
    cut = x.shape[-1] // 4
    return np.mean(x[..., cut : x.shape[-1] - cut], axis=-1)


def bootstrap_ci(
    x: np.ndarray,
    statistic: Statistic = mean,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of ``statistic`` over seeds.

    Args:
        x: (S,) or (S, E) values, seeds on axis 0; a column (E) may hold NaN for seeds that
            did not reach it: each column is resampled over its own finite seeds, the same
            resample indices for columns with the same seeds.
        statistic: maps (..., n) to (...) over the last axis (:func:`mean`, :func:`iqm`).

    Returns:
        ``(low, high)``, each of shape x.shape[1:]; NaN where fewer than 2 seeds.
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:  # no seeds, or no steps
        return np.full(x.shape[1:], np.nan), np.full(x.shape[1:], np.nan)
    flat = x.reshape(x.shape[0], -1)
    low = np.full(flat.shape[1], np.nan)
    high = np.full(flat.shape[1], np.nan)
    alpha = (1.0 - confidence) / 2.0
    finite = np.isfinite(flat)
    masks, inverse = np.unique(finite.T, axis=0, return_inverse=True)
    for group, mask in enumerate(masks):
        n = int(mask.sum())
        if n < 2:
            continue
        cols = np.flatnonzero(inverse.ravel() == group)
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, n, size=(n_resamples, n))
        values = flat[mask][:, cols]  # (n, C)
        resampled = values[idx]  # (B, n, C)
        stats = statistic(np.moveaxis(resampled, 1, -1))  # (B, C)
        low[cols], high[cols] = np.quantile(stats, [alpha, 1.0 - alpha], axis=0)
    return low.reshape(x.shape[1:]), high.reshape(x.shape[1:])


def summarise(x: np.ndarray, **bootstrap: float) -> dict[str, float]:
    """Seeds' values ``x`` (S,) -> n, mean, IQM and the mean's bootstrap interval."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": np.nan, "iqm": np.nan, "low": np.nan, "high": np.nan}
    low, high = bootstrap_ci(x, mean, **bootstrap)  # type: ignore[arg-type]
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "iqm": float(iqm(x)),
        "low": float(low),
        "high": float(high),
    }


def curve_summary(values: np.ndarray, **bootstrap: float) -> dict[str, np.ndarray]:
    """Seeds' curves ``values`` (S, E), NaN past a seed's last point -> per grid point (E,):
    ``n`` (seeds there), ``mean``, ``low``, ``high`` (the mean's bootstrap interval)."""
    values = np.asarray(values, dtype=float)
    n = np.isfinite(values).sum(axis=0)
    with np.errstate(invalid="ignore"):
        avg = np.where(n > 0, np.nansum(values, axis=0) / np.maximum(n, 1), np.nan)
    low, high = bootstrap_ci(values, mean, **bootstrap)  # type: ignore[arg-type]
    return {"n": n, "mean": avg, "low": low, "high": high}


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X = Y) over all pairs of a seed of X and a seed of Y (the
    Mann-Whitney U statistic divided by n_x n_y). ``x``: (n,), ``y``: (m,) -> a float in [0, 1]."""
    x = np.asarray(x, dtype=float)[:, None]
    y = np.asarray(y, dtype=float)[None, :]
    if x.size == 0 or y.size == 0:
        return float("nan")
    return float(np.mean((x > y) + 0.5 * (x == y)))


def probability_of_improvement_ci(
    x: np.ndarray,
    y: np.ndarray,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> tuple[float, float]:
    """Percentile bootstrap interval of :func:`probability_of_improvement`, X's and Y's seeds
    resampled independently (stratified by algorithm). ``x``: (n,), ``y``: (m,)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 2 or y.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    bx = x[rng.integers(0, x.size, size=(n_resamples, x.size))][:, :, None]  # (B, n, 1)
    by = y[rng.integers(0, y.size, size=(n_resamples, y.size))][:, None, :]  # (B, 1, m)
    p = np.mean((bx > by) + 0.5 * (bx == by), axis=(1, 2))
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(p, [alpha, 1.0 - alpha])
    return float(low), float(high)
