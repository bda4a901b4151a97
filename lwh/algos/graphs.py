"""Compiled graphs called without Dynamo's per-call cost, on the CPU.

``torch.compile`` checks its guards and rebuilds the function's Python results on every
call: at the learner's sizes (a forward pass of 16 observations, the gradient of a
20-sample segment) about 80 µs a call here, 37 calls an iteration. :class:`DirectGraph`
traces a pure function of tensors once per input signature (shapes, strides, dtypes,
devices) into an aten graph (``make_fx`` with fake tensors: ``torch.func``'s transforms
traced through, nothing computed), compiles it with inductor (``compile_fx``, what
``torch.compile`` runs on the graphs it captures) and from then on calls the compiled graph
itself. Its only guard is the signature: the function's network, loss and settings are fixed
when it is built, and everything that changes between calls (the parameters, the data, the
entropy coefficients) is an input.

A function that cannot be traced so (data-dependent Python control flow) is called through
``torch.compile`` instead, correct and slower; :attr:`DirectGraph.fallbacks` counts that.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import torch

log = logging.getLogger(__name__)

Graph = Callable[..., tuple[torch.Tensor, ...]]


def signature(x: Any) -> Any:
    """What a compiled graph assumes of one argument: a tensor's shape, strides, dtype and
    device; any other argument (hashable) is a constant of the graph."""
    if isinstance(x, torch.Tensor):
        return (x.shape, x.stride(), x.dtype, x.device)
    return x


class DirectGraph:
    """``fn`` compiled with inductor, one graph per argument signature, called directly.

    Args:
        fn: a pure function ``fn(*args) -> tuple of tensors``, each argument a tensor or a
            hashable constant; it must not mutate its arguments, and reads no tensor that
            changes other than them (tensors it closes over are constants of its graphs).
    """

    def __init__(self, fn: Callable[..., tuple[torch.Tensor, ...]]):
        self.fn = fn
        self.graphs: dict[tuple[Any, ...], Graph | None] = {}
        self._compiled: Graph | None = None
        #: Signatures called through ``torch.compile`` (their trace failed).
        self.fallbacks = 0

    def __call__(self, *args: Any) -> tuple[torch.Tensor, ...]:
        key = tuple(map(signature, args))
        try:
            graph = self.graphs[key]
        except KeyError:
            graph = self.graphs[key] = self._trace(args)
        if graph is None:
            return self.fallback(*args)
        return graph(*args)

    def fallback(self, *args: Any) -> tuple[torch.Tensor, ...]:
        """The call through ``torch.compile``."""
        if self._compiled is None:
            self._compiled = torch.compile(self.fn, dynamic=False)
        return self._compiled(*args)

    def _trace(self, args: tuple[Any, ...]) -> Graph | None:
        """The compiled graph of these arguments' signature (None: ``fn`` does not trace
        with fake tensors)."""
        from torch._inductor.compile_fx import compile_fx
        from torch._subclasses.fake_tensor import FakeTensorMode
        from torch.fx.experimental.proxy_tensor import make_fx
        from torch.fx.experimental.symbolic_shapes import ShapeEnv

        tensors = [i for i, x in enumerate(args) if isinstance(x, torch.Tensor)]

        def traced(*inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
            call = list(args)
            for i, x in zip(tensors, inputs, strict=True):
                call[i] = x
            out = self.fn(*call)
            if not isinstance(out, tuple) or not all(isinstance(t, torch.Tensor) for t in out):
                raise TypeError(f"{self.fn} must return a tuple of tensors, got {type(out).__name__}")
            return out

        inputs = [args[i] for i in tensors]
        try:
            gm = make_fx(traced, tracing_mode="fake")(*inputs)
        except Exception as exc:
            self.fallbacks += 1
            log.debug(
                "%s does not trace with fake tensors (%s); calling it through torch.compile", self.fn, exc
            )
            return None
        # Fake inputs from a mode with a shape environment (static shapes): what inductor's
        # FX graph cache keys on, so that a graph compiled once loads from the cache after.
        mode = FakeTensorMode(shape_env=ShapeEnv(), static_shapes=True)
        fakes = [mode.from_tensor(x, static_shapes=True) for x in inputs]
        compiled = compile_fx(gm, fakes, config_patches={"cpp_wrapper": True})
        if len(tensors) == len(args):
            return lambda *args: tuple(compiled(*args))
        return lambda *args: tuple(compiled(*[args[i] for i in tensors]))
