"""Counter-based normal draws on any engine: draw i of member k is a pure function of the
member's 64-bit key and i (splitmix64, then Box-Muller), so K members' noise is one array
expression on the device, a member draws the same numbers alone and in any population, and
the generator's whole state is one counter (what a checkpoint keeps).

The numpy engine keeps numpy's generators (its runs are unchanged); the torch engine draws
its action noise here, where a per-member ``torch.Generator`` would cost one call per member
and step and could not be captured in a CUDA graph.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lwh.engine import Engine, namespace
from lwh.engine.hashing import _shift_right, splitmix64

_TWO_PI = 2.0 * math.pi
_2_POW_M53 = 2.0**-53


def uniform_open(z: Any) -> Any:
    """float64 uniforms in (0, 1) from int64 hash outputs: their top 53 bits, plus half a step."""
    xp = namespace(z)
    if xp is np:
        top = (np.asarray(z).view(np.uint64) >> np.uint64(11)).astype(np.float64)
    else:
        top = xp.astype(_shift_right(xp, z, 11), xp.float64)
    return (top + 0.5) * _2_POW_M53


def counter_normal(keys: Any, counter: int, shape: tuple[int, ...]) -> Any:
    """Standard normal float32 draws, (K, *shape): member k's ``counter``-th block of
    ``prod(shape)`` draws from the stream of ``keys[k]`` (int64, on the engine's device).

    Block ``counter`` uses hash outputs ``2 n counter .. 2 n (counter + 1) - 1`` (n =
    ``prod(shape)``): the first n give the radii, the last n the angles (Box-Muller).
    """
    xp = namespace(keys)
    n = math.prod(shape)
    index = xp.arange(2 * n * counter, 2 * n * (counter + 1), dtype=xp.int64, device=_device(keys))
    u = uniform_open(splitmix64(keys[:, None], index[None, :]))
    radius = xp.sqrt(-2.0 * xp.log(u[:, :n]))
    draws = radius * xp.cos(_TWO_PI * u[:, n:])
    return xp.reshape(xp.astype(draws, xp.float32), (keys.shape[0], *shape))


def member_keys(engine: Engine, rngs: list[np.random.Generator]) -> Any:
    """One uniform 64-bit key per member (int64 with its bits), drawn from each member's
    generator, as an array of ``engine``."""
    keys = np.array(
        [rng.integers(0, np.iinfo(np.uint64).max, dtype=np.uint64, endpoint=True) for rng in rngs],
        dtype=np.uint64,
    )
    return engine.asarray(keys.view(np.int64))


def _device(x: Any) -> Any:
    return "cpu" if isinstance(x, np.ndarray) else x.device
