"""The few array operations the array API standard leaves out and the learner needs, one
function each for numpy and torch: writing into an existing buffer (the gradient buffer, a
masked copy) and memory layout. numpy keeps its ``out=`` forms (no temporaries); torch
takes the equivalent tensor methods."""

from __future__ import annotations

from typing import Any

import numpy as np

from lwh.engine import is_numpy


def matmul_into(a: Any, b: Any, out: Any) -> None:
    """``out[...] = a @ b``."""
    if is_numpy(out):
        np.matmul(a, b, out=out)
    else:
        out.copy_(a @ b)


def sum_into(x: Any, axis: int, out: Any) -> None:
    """``out[...] = x.sum(axis)``."""
    if is_numpy(out):
        np.sum(x, axis=axis, out=out)
    else:
        out.copy_(x.sum(dim=axis))


def copy_where(dst: Any, src: Any, mask: Any) -> None:
    """``dst[mask] = src[mask]`` (broadcast)."""
    if is_numpy(dst):
        np.copyto(dst, src, where=mask)
    else:
        dst.copy_(src.where(mask, dst))


def contiguous(x: Any) -> Any:
    """``x`` in C order (``x`` itself where it is already)."""
    return np.ascontiguousarray(x) if is_numpy(x) else x.contiguous()


def shares_memory(a: Any, b: Any) -> bool:
    """Whether ``a`` and ``b`` are views of the same memory."""
    if is_numpy(a):
        return bool(np.shares_memory(a, b))
    return a.untyped_storage().data_ptr() == b.untyped_storage().data_ptr()


def reshape_view(x: Any, shape: tuple[int, ...]) -> Any:
    """``x`` reshaped without a copy.

    Raises:
        AssertionError: the reshape would copy (a gradient written into it would be lost).
    """
    out = x.reshape(shape)
    if not shares_memory(out, x):
        raise AssertionError(f"reshaping {tuple(x.shape)} to {shape} copies")
    return out


def sum64(x: Any, axis: int | tuple[int, ...]) -> Any:
    """The sum over ``axis`` accumulated in float64 (numpy's ``sum(dtype=float64)``)."""
    if is_numpy(x):
        return x.sum(axis, dtype=np.float64)
    import torch

    return torch.sum(x, dim=axis, dtype=torch.float64)


def mean64(x: Any, axis: int) -> Any:
    """The mean over ``axis`` accumulated in float64."""
    if is_numpy(x):
        return x.mean(axis, dtype=np.float64)
    import torch

    return torch.mean(x, dim=axis, dtype=torch.float64)
