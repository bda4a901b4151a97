"""DirectGraph: one compiled graph per input signature, equal to the function it compiles,
Dynamo's torch.compile where the function does not trace."""

from __future__ import annotations

import pytest
import torch

from lwh.algos.graphs import DirectGraph


def affine(w: torch.Tensor, x: torch.Tensor, scale: float) -> tuple[torch.Tensor, ...]:
    y = torch.tanh(x @ w) * scale
    return y, y.sum()


@pytest.mark.e2e  # inductor compiles two C++ graphs (about 20 s cold on 2 cores)
def test_a_direct_graph_equals_its_function_and_compiles_once_a_signature():
    g = DirectGraph(affine)
    w, x = torch.randn(4, 3), torch.randn(5, 4)
    for _ in range(3):
        out = g(w, x, 2.0)
        want = affine(w, x, 2.0)
        assert isinstance(out, tuple) and len(out) == 2
        torch.testing.assert_close(out[0], want[0], rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(out[1], want[1], rtol=1e-5, atol=1e-5)
    assert len(g.graphs) == 1 and g.fallbacks == 0
    g(w, torch.randn(7, 4), 2.0)  # another shape: a second graph
    g(w, x, 2.0)  # the first again: no third
    assert len(g.graphs) == 2


def data_dependent(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
    if float(x.sum()) > 0:  # Python control flow on a value: fake tensors cannot trace it
        return (x * 2,)
    return (x * 3,)


@pytest.mark.e2e
def test_a_function_that_does_not_trace_goes_through_torch_compile_and_stays_correct():
    g = DirectGraph(data_dependent)
    x = torch.ones(3)
    assert torch.equal(g(x)[0], x * 2)
    assert torch.equal(g(-x)[0], -x * 3)
    assert g.fallbacks == 1  # one signature, traced once, failed once
