"""Building heights of N envs: procedural from a 64-bit key per task, or an explicit grid.

A random task does not store its (G x G) height grid: the level of cell n = gi * G + gj is
the n-th output of the splitmix64 stream seeded by the task's key, reduced modulo the
number of levels. Each cell is thus an independent uniform draw (bias below 1e-18), the
grid is fully determined by the key (``procedural_heights`` rebuilds it), a reset costs one
draw instead of G * G, and memory does not grow with G. Scenarios placed by the user keep
their grid explicitly.

The hash (``lwh.engine.hashing``) gives the same bits on every engine.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lwh.engine import NUMPY, Engine, namespace
from lwh.engine.hashing import splitmix64, unsigned_mod
from lwh.envs.params import NavParams

_U64_MAX = np.iinfo(np.uint64).max


def draw_key(rng: np.random.Generator) -> np.uint64:
    """A uniform 64-bit task key."""
    return rng.integers(0, _U64_MAX, dtype=np.uint64, endpoint=True)


def as_signed_keys(keys: Any) -> np.ndarray:
    """uint64 task keys as the int64 arrays the hash takes (same bits)."""
    return np.asarray(keys, dtype=np.uint64).view(np.int64)


def _levels(key: Any, cell: Any, params: NavParams) -> Any:
    span = params.height_level_max - params.height_level_min + 1
    return unsigned_mod(splitmix64(key, cell), span) + params.height_level_min


def procedural_heights(key: int | np.uint64, params: NavParams) -> np.ndarray:
    """The full (G, G) height grid, metres, of the task with ``key``."""
    size = params.grid_size
    cell = np.arange(size * size, dtype=np.int64).reshape(size, size)
    levels = _levels(as_signed_keys(key), cell, params)
    return params.height_base_m + params.height_step_m * levels.astype(np.float64)


class Terrain:
    """Which cells hold obstacles, for N envs (see the module docstring).

    ``key`` is a numpy uint64 array (what checkpoints hold); the engine's arrays used by
    :meth:`obstacle` follow it through :meth:`set_procedural` and :meth:`load_keys`.
    """

    def __init__(self, num_envs: int, params: NavParams, engine: Engine = NUMPY):
        self.params, self.engine = params, engine
        self.key = np.zeros(num_envs, dtype=np.uint64)
        self.explicit = np.zeros(num_envs, dtype=bool)
        self._key = engine.asarray(self.key.view(np.int64))  # the hash's int64 keys, on the device
        self._any_explicit = False
        self._explicit = engine.asarray(self.explicit)  # the mask on the device, for obstacle()
        self._grid: Any = None  # (N, G, G) bool on the device, allocated on first use
        self._heights: np.ndarray | None = None  # (N, G, G) float32, for rendering
        levels = np.arange(params.height_level_min, params.height_level_max + 1)
        by_level = params.height_base_m + params.height_step_m * levels > params.altitude_m
        self._obstacle_by_level = engine.asarray(by_level)

    def set_procedural(self, indices: np.ndarray, keys: np.ndarray) -> None:
        """Envs ``indices`` run the random tasks with ``keys`` (uint64)."""
        self.key[indices] = keys
        self.explicit[indices] = False
        self._any_explicit = bool(self.explicit.any())
        rows = self.engine.asarray(indices)
        self._key[rows] = self.engine.asarray(as_signed_keys(keys))
        self._explicit[rows] = False

    def load_keys(self, keys: np.ndarray) -> None:
        """Every env runs the random task of ``keys`` (a checkpoint's)."""
        self.set_procedural(np.arange(self.key.size), np.asarray(keys, dtype=np.uint64))

    def set_explicit(self, i: int, heights: np.ndarray) -> None:
        """Env ``i`` runs a scenario with this (G, G) height grid."""
        if self._grid is None:
            n, size = self.key.size, self.params.grid_size
            self._grid = self.engine.xp.zeros(
                (n, size, size), dtype=self.engine.xp.bool, device=self.engine.device
            )
            self._heights = np.zeros((n, size, size), dtype=np.float32)
        self._grid[i] = self.engine.asarray(np.asarray(heights) > self.params.altitude_m)
        self._heights[i] = heights
        self.explicit[i] = True
        self._explicit[i] = True
        self._any_explicit = True

    def obstacle(self, gi: Any, gj: Any, env: Any = None) -> Any:
        """Whether cell (gi, gj) of each env holds an obstacle.

        The procedural answer extends past the grid's edge (the hash takes any index) and a
        placed grid reads its nearest edge cell there: callers mask the cells outside.

        Args:
            gi, gj: (n, ., .) grid indices (int64 arrays of the engine), broadcasting together.
            env: (n,) int64 which env each row is; all of them, in order, by default.
        """
        xp = namespace(gi)
        size = self.params.grid_size
        key = self._key if env is None else self._key[env]
        z = unsigned_mod(splitmix64(key[:, None, None], gi * size + gj), self._obstacle_by_level.shape[0])
        result = self._obstacle_by_level[z]
        if self._any_explicit:
            if env is None:
                env = xp.arange(gi.shape[0], dtype=xp.int64, device=self.engine.device)
            env = env[:, None, None]
            shape = result.shape
            placed = self._grid[
                xp.broadcast_to(env, shape),
                xp.broadcast_to(xp.clip(gi, 0, size - 1), shape),
                xp.broadcast_to(xp.clip(gj, 0, size - 1), shape),
            ]
            result = xp.where(self._explicit[env], placed, result)
        return result

    def heights(self, i: int) -> np.ndarray:
        """The (G, G) height grid of env ``i``, metres."""
        if self.explicit[i]:
            assert self._heights is not None
            return self._heights[i].astype(np.float64)
        return procedural_heights(self.key[i], self.params)
