"""Each member's action noise, one source per engine: numpy's generators on the numpy engine
(one per member, as its runs always drew), counter-based draws on the device otherwise
(``lwh.engine.random``: one array expression for all members, state one counter).

Either way member k's noise depends only on its own seed: it draws the same numbers alone
and in any population.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lwh.engine import Engine
from lwh.engine.random import counter_normal, member_keys


class GeneratorNoise:
    """Standard normal (K, J, A) draws from K numpy generators (the numpy engine)."""

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = list(rngs)
        self._buf: np.ndarray | None = None

    def draw(self, J: int, A: int) -> np.ndarray:
        """Member k's next (J, A) draws in row k (a buffer the next call overwrites)."""
        if self._buf is None or self._buf.shape != (len(self.rngs), J, A):
            self._buf = np.empty((len(self.rngs), J, A), dtype=np.float32)
        for k, rng in enumerate(self.rngs):
            self._buf[k] = rng.standard_normal((J, A), dtype=np.float32)
        return self._buf

    def state(self, k: int) -> Any:
        """Member k's generator state."""
        return self.rngs[k].bit_generator.state

    def load(self, states: list[Any]) -> None:
        """Restore every member's :meth:`state`."""
        for rng, s in zip(self.rngs, states, strict=True):
            rng.bit_generator.state = s

    def keep(self, members: list[int]) -> None:
        """Go on with ``members``' generators only."""
        self.rngs = [self.rngs[k] for k in members]


class CounterNoise:
    """Standard normal (K, J, A) draws on ``engine``'s device from each member's key
    (drawn once from its generator) and a shared draw counter."""

    def __init__(self, rngs: list[np.random.Generator], engine: Engine):
        self.engine = engine
        self.keys = member_keys(engine, rngs)
        self.counter = 0

    def draw(self, J: int, A: int) -> Any:
        """Every member's next (J, A) block of draws."""
        out = counter_normal(self.keys, self.counter, (J, A))
        self.counter += 1
        return out

    def state(self, k: int) -> dict[str, int]:
        """Member k's key (its 64 bits as an int64) and the draw counter."""
        return {"key": int(self.keys[k]), "counter": self.counter}

    def load(self, states: list[Any]) -> None:
        """Restore every member's :meth:`state` (one counter: members resume together)."""
        counters = {int(s["counter"]) for s in states}
        if len(counters) != 1:
            raise ValueError(f"members of a population resume at one noise counter, got {sorted(counters)}")
        self.keys = self.engine.asarray(np.array([int(s["key"]) for s in states], dtype=np.int64))
        self.counter = counters.pop()

    def keep(self, members: list[int]) -> None:
        """Go on with ``members``' keys only."""
        self.keys = self.keys[self.engine.asarray(np.asarray(members, dtype=np.int64))]


def make_noise(rngs: list[np.random.Generator], engine: Engine) -> GeneratorNoise | CounterNoise:
    """The engine's noise source for members seeded with ``rngs``."""
    return GeneratorNoise(rngs) if engine.is_numpy else CounterNoise(rngs, engine)
