"""A vectorised sum tree (with a min tree beside it) for prioritized replay.

Leaves hold priorities; each inner node holds the sum (and the minimum) of its two
children, so sampling in proportion to priority is a descent from the root, and updating a
batch of leaves re-adds one level at a time. Every operation works on a whole batch of
indices with numpy, so a batch costs O(batch x log capacity) array operations, not Python
loops over samples.
"""

from __future__ import annotations

import numpy as np


class SumTree:
    """Priorities of ``capacity`` slots; sample slots with probability priority / total.

    Args:
        capacity: number of slots (rounded up to a power of two inside).
    """

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.leaves = 1 << max(0, (self.capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self.sums = np.zeros(2 * self.leaves)
        self.mins = np.full(2 * self.leaves, np.inf)

    @property
    def total(self) -> float:
        """Sum of all priorities."""
        return float(self.sums[1])

    @property
    def min(self) -> float:
        """Smallest priority of the slots that hold one (inf if none)."""
        return float(self.mins[1])

    def get(self, index: np.ndarray) -> np.ndarray:
        """Priorities of slots ``index``."""
        return self.sums[self.leaves + np.asarray(index)]

    def update(self, index: np.ndarray, priority: np.ndarray) -> None:
        """Set the priorities of slots ``index`` (the last value wins for a repeated slot)."""
        index = np.asarray(index, dtype=np.int64)
        priority = np.broadcast_to(np.asarray(priority, dtype=np.float64), index.shape)
        if index.size == 0:
            return
        if index.min() < 0 or index.max() >= self.capacity:
            raise IndexError(f"slot out of range [0, {self.capacity})")
        if not np.all(np.isfinite(priority)) or priority.min() < 0:
            raise ValueError("priorities must be finite and >= 0")
        node = self.leaves + index
        self.sums[node] = priority
        self.mins[node] = priority
        node = np.unique(node >> 1)
        while node[0] >= 1:
            left, right = 2 * node, 2 * node + 1
            self.sums[node] = self.sums[left] + self.sums[right]
            self.mins[node] = np.minimum(self.mins[left], self.mins[right])
            if node[0] == 1:
                break
            node = np.unique(node >> 1)

    def find(self, mass: np.ndarray) -> np.ndarray:
        """The slot whose cumulative priority interval contains each ``mass`` in [0, total)."""
        mass = np.array(mass, dtype=np.float64)
        node = np.ones(mass.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * node
            go_right = mass >= self.sums[left]
            mass -= np.where(go_right, self.sums[left], 0.0)
            node = left + go_right
        # Rounding can step past the last slot that holds mass: stay on held slots.
        return np.minimum(node - self.leaves, self.capacity - 1)

    def sample(self, batch: int, rng: np.random.Generator) -> np.ndarray:
        """``batch`` slots, stratified: one uniform draw in each of ``batch`` equal parts of
        the total mass (the usual prioritized-replay sampling)."""
        if self.total <= 0:
            raise ValueError("cannot sample from a tree whose priorities are all 0")
        bounds = np.linspace(0.0, self.total, batch + 1)
        mass = rng.uniform(bounds[:-1], bounds[1:])
        return self.find(np.minimum(mass, np.nextafter(self.total, 0.0)))
