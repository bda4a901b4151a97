"""The few array operations the array API standard leaves out and the learner needs, one
function each for numpy and torch: writing into an existing buffer (the gradient buffer, a
masked copy) and memory layout. numpy keeps its ``out=`` forms (no temporaries); torch
takes the equivalent tensor methods."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from lwh.engine import is_numpy


@dataclass(frozen=True)
class BackwardOps:
    """The operations a hand-written backward pass calls per layer, chosen once for an array
    type (:func:`backward_ops`): numpy's own functions and methods, or torch's, without the
    per-call type check and the namespace's Python wrappers (about 1 µs a call each, some
    50 calls a backward pass)."""

    #: ``permute(x, *axes)``: the axes reordered (a view).
    permute: Callable[..., Any]
    #: ``matmul_into(a, b, out)``, ``sum_into(x, axis, out)``, ``copy_where(dst, src, mask)``.
    matmul_into: Callable[[Any, Any, Any], None]
    sum_into: Callable[[Any, int, Any], None]
    copy_where: Callable[[Any, Any, Any], None]
    matmul: Callable[[Any, Any], Any]


def _np_matmul_into(a: Any, b: Any, out: Any) -> None:
    np.matmul(a, b, out=out)


def _np_sum_into(x: Any, axis: int, out: Any) -> None:
    np.sum(x, axis=axis, out=out)


def _np_copy_where(dst: Any, src: Any, mask: Any) -> None:
    np.copyto(dst, src, where=mask)


_NUMPY_OPS = BackwardOps(np.ndarray.transpose, _np_matmul_into, _np_sum_into, _np_copy_where, np.matmul)


def backward_ops(x: Any) -> BackwardOps:
    """The :class:`BackwardOps` of ``x``'s array type (numpy or torch)."""
    if is_numpy(x):
        return _NUMPY_OPS
    import torch

    return BackwardOps(torch.Tensor.permute, matmul_into, sum_into, copy_where, torch.matmul)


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
