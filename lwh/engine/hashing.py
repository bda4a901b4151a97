"""splitmix64 as an array function on every engine: a counter-based hash that the procedural
terrain (one key per task, one output per cell) and the torch engine's action noise (one key
per member, one output per draw) both index.

It is written in signed 64-bit arithmetic, which every array library has (torch has no
unsigned shifts): products and sums wrap modulo 2**64 alike, a logical right shift is the
arithmetic one masked, and the unsigned residue is recovered from the signed one. numpy
takes the unsigned form directly (fewer passes). The bits are those of the unsigned
definition on every engine.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lwh.engine import namespace


def _signed(value: int) -> int:
    """The int64 with the same 64 bits as the unsigned ``value``."""
    return value - (1 << 64) if value >= 1 << 63 else value


_GOLDEN = _signed(0x9E3779B97F4A7C15)
_MIX1 = _signed(0xBF58476D1CE4E5B9)
_MIX2 = _signed(0x94D049BB133111EB)
_U_GOLDEN, _U_MIX1, _U_MIX2 = (
    np.uint64(0x9E3779B97F4A7C15),
    np.uint64(0xBF58476D1CE4E5B9),
    np.uint64(0x94D049BB133111EB),
)


def _shift_right(xp: Any, z: Any, bits: int) -> Any:
    """Logical right shift of int64 ``z`` (the unsigned shift's bits)."""
    return xp.bitwise_and(xp.bitwise_right_shift(z, bits), (1 << (64 - bits)) - 1)


def splitmix64(key: Any, index: Any) -> Any:
    """The ``index``-th output (0-based) of the splitmix64 generator seeded with ``key``.

    Both arguments are int64 arrays holding the unsigned values' bits (broadcast); so is the
    result. Arithmetic wraps modulo 2**64.
    """
    xp = namespace(key, index)
    if xp is np:  # numpy has unsigned shifts: the same bits in fewer passes
        u = np.asarray(key).view(np.uint64) + (np.asarray(index).view(np.uint64) + np.uint64(1)) * _U_GOLDEN
        u = (u ^ (u >> np.uint64(30))) * _U_MIX1
        u = (u ^ (u >> np.uint64(27))) * _U_MIX2
        return (u ^ (u >> np.uint64(31))).view(np.int64)
    z = key + (index + 1) * _GOLDEN
    z = xp.bitwise_xor(z, _shift_right(xp, z, 30)) * _MIX1
    z = xp.bitwise_xor(z, _shift_right(xp, z, 27)) * _MIX2
    return xp.bitwise_xor(z, _shift_right(xp, z, 31))


def unsigned_mod(z: Any, span: int) -> Any:
    """``u mod span`` of the unsigned 64-bit values ``u`` whose bits the int64 ``z`` holds."""
    xp = namespace(z)
    if xp is np:
        return (np.asarray(z).view(np.uint64) % np.uint64(span)).astype(np.int64)
    wrap = (1 << 64) % span  # u = z + 2**64 where z < 0
    return xp.remainder(xp.remainder(z, span) + xp.where(z < 0, wrap, 0), span)
