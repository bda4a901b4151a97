"""Vectorised sum trees (with min trees beside them) for prioritized replay.

Leaves hold priorities; each inner node holds the sum (and the minimum) of its two
children, so sampling in proportion to priority is a descent from the root, and updating a
batch of leaves re-adds one level at a time. Every operation works on a whole batch of
indices with numpy, so a batch costs O(batch x log capacity) array operations, not Python
loops over samples. ``trees=K`` holds K independent trees (one per member of a population)
in one array, so K members' batches are one descent.
"""

from __future__ import annotations

import numpy as np


class SumTree:
    """Priorities of ``capacity`` slots in each of ``trees`` trees; sample slots with
    probability priority / total of their tree.

    With one tree, indices may be 1-D arrays; with K trees they are (K, B), row k
    addressing tree k.

    Args:
        capacity: number of slots per tree (rounded up to a power of two inside).
        trees: K, independent trees.
    """

    def __init__(self, capacity: int, trees: int = 1):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if trees < 1:
            raise ValueError(f"trees must be >= 1, got {trees}")
        self.capacity, self.trees = int(capacity), int(trees)
        self.leaves = 1 << max(0, (self.capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self.width = 2 * self.leaves  # nodes of one tree (node 0 unused, 1 is the root)
        self.sums = np.zeros(self.trees * self.width)
        self.mins = np.full(self.trees * self.width, np.inf)
        self.offsets = (np.arange(self.trees) * self.width)[:, None]  # (K, 1)

    def _shape(self, index: np.ndarray) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64)
        if self.trees == 1 and index.ndim == 1:
            return index[None]
        if index.ndim != 2 or index.shape[0] != self.trees:
            raise ValueError(f"indices of {self.trees} trees must be ({self.trees}, B), got {index.shape}")
        return index

    def _out(self, x: np.ndarray, like: np.ndarray) -> np.ndarray:
        return x[0] if self.trees == 1 and np.ndim(like) == 1 else x

    @property
    def total(self) -> float | np.ndarray:
        """Sum of all priorities (per tree, (K,), when there are several)."""
        t = self.sums[self.offsets[:, 0] + 1]
        return float(t[0]) if self.trees == 1 else t

    @property
    def min(self) -> float | np.ndarray:
        """Smallest priority of the slots that hold one (inf if none); per tree if several."""
        m = self.mins[self.offsets[:, 0] + 1]
        return float(m[0]) if self.trees == 1 else m

    def get(self, index: np.ndarray) -> np.ndarray:
        """Priorities of slots ``index``."""
        idx = self._shape(index)
        return self._out(self.sums[self.offsets + self.leaves + idx], index)

    def update(self, index: np.ndarray, priority: np.ndarray) -> None:
        """Set the priorities of slots ``index`` (the last value wins for a repeated slot)."""
        idx = self._shape(index)
        priority = np.broadcast_to(np.asarray(priority, dtype=np.float64).reshape(-1), idx.size)
        if idx.size == 0:
            return
        if idx.min() < 0 or idx.max() >= self.capacity:
            raise IndexError(f"slot out of range [0, {self.capacity})")
        if not np.all(np.isfinite(priority)) or priority.min() < 0:
            raise ValueError("priorities must be finite and >= 0")
        node = (self.offsets + self.leaves + idx).reshape(-1)
        self.sums[node] = priority
        self.mins[node] = priority
        local = self.leaves + idx  # (K, B) node numbers within each tree
        for _ in range(self.depth):
            local = local >> 1
            node = np.unique((self.offsets + local).reshape(-1))
            base = node - (node // self.width) * self.width  # node within its tree
            left = node + base  # offset + 2 * base
            self.sums[node] = self.sums[left] + self.sums[left + 1]
            self.mins[node] = np.minimum(self.mins[left], self.mins[left + 1])

    def update_range(self, lo: int, hi: int, priority: np.ndarray) -> None:
        """Set the priorities of the contiguous slots ``[lo, hi)`` of every tree ((K, hi -
        lo) values, or a scalar): as :meth:`update`, in slices instead of sorted unique
        nodes (new transitions arrive this way)."""
        if not 0 <= lo < hi <= self.capacity:
            raise IndexError(f"slots [{lo}, {hi}) out of range [0, {self.capacity})")
        priority = np.broadcast_to(np.asarray(priority, dtype=np.float64), (self.trees, hi - lo))
        if not np.all(np.isfinite(priority)) or priority.min() < 0:
            raise ValueError("priorities must be finite and >= 0")
        sums = self.sums.reshape(self.trees, self.width)
        mins = self.mins.reshape(self.trees, self.width)
        lo, hi = self.leaves + lo, self.leaves + hi
        sums[:, lo:hi] = priority
        mins[:, lo:hi] = priority
        for _ in range(self.depth):
            lo, hi = lo >> 1, ((hi - 1) >> 1) + 1
            left = sums[:, 2 * lo : 2 * hi : 2]
            sums[:, lo:hi] = left + sums[:, 2 * lo + 1 : 2 * hi : 2]
            mins[:, lo:hi] = np.minimum(mins[:, 2 * lo : 2 * hi : 2], mins[:, 2 * lo + 1 : 2 * hi : 2])

    def find(self, mass: np.ndarray) -> np.ndarray:
        """The slot whose cumulative priority interval (in its tree) contains each ``mass``
        in [0, total)."""
        m = np.array(mass, dtype=np.float64)
        m2 = m[None] if self.trees == 1 and m.ndim == 1 else m
        node = np.ones(m2.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * node
            left_sum = self.sums[self.offsets + left]
            # Never into an empty right subtree: rounding in the running mass could step
            # there and land on a slot without priority.
            go_right = (m2 >= left_sum) & (self.sums[self.offsets + left + 1] > 0)
            m2 -= np.where(go_right, left_sum, 0.0)
            node = left + go_right
        # Rounding can step past the last slot that holds mass: stay on held slots.
        return self._out(np.minimum(node - self.leaves, self.capacity - 1), m)

    def sample(self, batch: int, rng: np.random.Generator | list[np.random.Generator]) -> np.ndarray:
        """``batch`` slots (per tree), stratified: one uniform draw in each of ``batch``
        equal parts of the tree's mass (the usual prioritized-replay sampling). ``rng``: one
        generator, or one per tree (tree k then draws from its own, as it would alone)."""
        total = np.atleast_1d(self.total)
        if (total <= 0).any():
            raise ValueError("cannot sample from a tree whose priorities are all 0")
        parts = np.arange(batch + 1) / batch
        bounds = total[:, None] * parts[None]
        if isinstance(rng, np.random.Generator):
            mass = rng.uniform(bounds[:, :-1], bounds[:, 1:])
        else:
            if len(rng) != self.trees:
                raise ValueError(f"need one generator per tree ({self.trees}), got {len(rng)}")
            mass = np.stack([g.uniform(b[:-1], b[1:]) for g, b in zip(rng, bounds, strict=True)])
        mass = np.minimum(mass, np.nextafter(total, 0.0)[:, None])
        out = self.find(mass)
        return out[0] if self.trees == 1 else out
