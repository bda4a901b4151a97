"""Building heights of N envs: procedural from a 64-bit key per task, or an explicit grid.

A random task does not store its (G x G) height grid: the level of cell n = gi * G + gj is
the n-th output of the splitmix64 stream seeded by the task's key, reduced modulo the
number of levels. Each cell is thus an independent uniform draw (bias below 1e-18), the
grid is fully determined by the key (``procedural_heights`` rebuilds it), a reset costs one
draw instead of G * G, and memory does not grow with G. Scenarios placed by the user keep
their grid explicitly.
"""

from __future__ import annotations

import numpy as np

from lwh.envs.params import NavParams

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


def splitmix64(key: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The ``index``-th output (0-based) of the splitmix64 generator seeded with ``key``.

    Both arguments are uint64 arrays (broadcast); arithmetic wraps modulo 2**64.
    """
    z = key + (index + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def draw_key(rng: np.random.Generator) -> np.uint64:
    """A uniform 64-bit task key."""
    return rng.integers(0, np.iinfo(np.uint64).max, dtype=np.uint64, endpoint=True)


def _levels(key: np.ndarray, cell: np.ndarray, params: NavParams) -> np.ndarray:
    span = np.uint64(params.height_level_max - params.height_level_min + 1)
    return (splitmix64(key, cell) % span).astype(np.int64) + params.height_level_min


def procedural_heights(key: int | np.uint64, params: NavParams) -> np.ndarray:
    """The full (G, G) height grid, metres, of the task with ``key``."""
    size = params.grid_size
    cell = np.arange(size * size, dtype=np.uint64).reshape(size, size)
    levels = _levels(np.asarray(key, dtype=np.uint64), cell, params)
    return params.height_base_m + params.height_step_m * levels.astype(np.float64)


class Terrain:
    """Which cells hold obstacles, for N envs (see the module docstring)."""

    def __init__(self, num_envs: int, params: NavParams):
        self.params = params
        self.key = np.zeros(num_envs, dtype=np.uint64)
        self.explicit = np.zeros(num_envs, dtype=bool)
        self._grid: np.ndarray | None = None  # (N, G, G) bool, allocated on first use
        self._heights: np.ndarray | None = None  # (N, G, G) float32, for rendering
        levels = np.arange(params.height_level_min, params.height_level_max + 1)
        self._obstacle_by_level = params.height_base_m + params.height_step_m * levels > params.altitude_m

    def set_procedural(self, i: int, key: np.uint64) -> None:
        """Env ``i`` runs the random task with ``key``."""
        self.key[i] = key
        self.explicit[i] = False

    def set_explicit(self, i: int, heights: np.ndarray) -> None:
        """Env ``i`` runs a scenario with this (G, G) height grid."""
        if self._grid is None:
            n, size = self.key.size, self.params.grid_size
            self._grid = np.zeros((n, size, size), dtype=bool)
            self._heights = np.zeros((n, size, size), dtype=np.float32)
        np.greater(heights, self.params.altitude_m, out=self._grid[i])
        self._heights[i] = heights
        self.explicit[i] = True

    def obstacle(self, env: np.ndarray, gi: np.ndarray, gj: np.ndarray) -> np.ndarray:
        """Whether cell (gi, gj) of env ``env`` holds an obstacle (indices inside the grid).

        Args:
            env: (n, 1, 1) env indices; gi, gj: grid indices broadcasting against it.
        """
        cell = (gi * self.params.grid_size + gj).astype(np.uint64)
        span = np.uint64(self._obstacle_by_level.size)
        z = splitmix64(self.key[env], cell) % span
        result = self._obstacle_by_level[z.astype(np.intp)]
        if self._grid is not None and self.explicit.any():
            rows = np.flatnonzero(self.explicit[env.reshape(-1)])
            env_b, gi_b, gj_b = np.broadcast_arrays(env, gi, gj)
            result[rows] = self._grid[env_b[rows], gi_b[rows], gj_b[rows]]
        return result

    def heights(self, i: int) -> np.ndarray:
        """The (G, G) height grid of env ``i``, metres."""
        if self.explicit[i]:
            assert self._heights is not None
            return self._heights[i].astype(np.float64)
        return procedural_heights(self.key[i], self.params)
