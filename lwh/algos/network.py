"""The networks as plain torch modules, and K members' parameters stacked in one buffer.

A network is an ordinary ``nn.Module`` (:class:`ActorCriticNet`, Fig. 2; :func:`mlp` for any
other). A population of K runs trains K copies of one module: their parameters live in one
``(K, R)`` float32 tensor, one row per member, each row every parameter of the module
flattened in ``named_parameters`` order and padded to a multiple of 64 floats
(:class:`ParamLayout`). A member's forward pass is ``torch.func.functional_call`` of the
module on its row unflattened into views; ``torch.func.vmap`` runs it for all K members at
once (one batched matrix product a layer). Gradients are autograd's, with respect to the
row, so an optimizer is a few elementwise lines over the whole ``(K, R)`` buffer
(``lwh.algos.optim``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn
from torch.func import functional_call

#: Fig. 2 (released code): the trunk's widths.
HIDDEN = (256, 256, 128, 128)
#: LeakyReLU's negative slope (Fig. 2).
SLOPE = 0.1
#: Floor of the policy's variance.
VAR_FLOOR = 1e-5
#: A row's width is a multiple of this many floats (vector kernels then treat a member's row
#: alike alone and in a population of any size).
ROW_ALIGN = 64

#: The trunk's activations by config name (``algo.network.activation``).
ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "leaky_relu": lambda: nn.LeakyReLU(SLOPE),
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
}


class Heads(NamedTuple):
    """The actor-critic's three heads: value (..., B), mean and variance (..., B, A)."""

    value: torch.Tensor
    mu: torch.Tensor
    var: torch.Tensor


def mlp(
    sizes: Sequence[int],
    activation: str = "leaky_relu",
    layer_norm: bool = False,
    last_activation: bool = True,
) -> nn.Sequential:
    """Linear layers of widths ``sizes`` (input first), each followed by LayerNorm (if
    ``layer_norm``) and the activation; the last layer's only if ``last_activation``.

    Raises:
        ValueError: an unknown activation (naming the allowed ones) or fewer than two sizes.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(
            f"network activation {activation!r} is not allowed; choose one of {sorted(ACTIVATIONS)}"
        )
    if len(sizes) < 2 or any(int(n) < 1 for n in sizes):
        raise ValueError(f"network widths must be >= 1, from the input on, got {list(sizes)}")
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(int(n_in), int(n_out)))
        if i < len(sizes) - 2 or last_activation:
            if layer_norm:
                layers.append(nn.LayerNorm(int(n_out)))
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class ActorCriticNet(nn.Module):
    """Fig. 2 (released code): a trunk (256-256-128-128, LeakyReLU(0.1) by default) and one
    linear layer to the three heads: value; mean = softsign; variance = 0.5 * (softsign + 1)
    + 1e-5.

    Args:
        obs_dim, act_dim: observation and action sizes.
        hidden: the trunk's widths.
        activation: the trunk's activation (:data:`ACTIVATIONS`).
        layer_norm: LayerNorm after each trunk layer, before its activation.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int = 2,
        hidden: Sequence[int] = HIDDEN,
        activation: str = "leaky_relu",
        layer_norm: bool = False,
    ):
        super().__init__()
        if not hidden:
            raise ValueError("network hidden widths: give at least one layer")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.trunk = mlp([obs_dim, *hidden], activation, layer_norm)
        self.head = nn.Linear(int(hidden[-1]), 1 + 2 * act_dim)

    def forward(self, obs: torch.Tensor) -> Heads:
        """The heads of a batch of observations (..., obs_dim)."""
        return split_heads(self.head(self.trunk(obs)), self.act_dim)


def split_heads(out: torch.Tensor, act_dim: int) -> Heads:
    """value = out[..., 0]; mean = softsign; variance = 0.5 * (softsign + 1) + 1e-5 (Fig. 2)."""
    squashed = out[..., 1:] / (1.0 + out[..., 1:].abs())
    return Heads(out[..., 0], squashed[..., :act_dim], 0.5 * (squashed[..., act_dim:] + 1.0) + VAR_FLOOR)


class ParamLayout:
    """Where each of a module's parameters lies in a member's row of the ``(K, R)`` buffer.

    Args:
        module: the network (its ``named_parameters``, in order; it must hold no buffers:
            a population's members would share them).
    """

    def __init__(self, module: nn.Module):
        if any(True for _ in module.buffers()):
            names = [n for n, _ in module.named_buffers()]
            raise ValueError(f"a stacked network cannot hold buffers (they would be shared): {names}")
        self.names: list[str] = []
        self.shapes: list[tuple[int, ...]] = []
        self.offsets: list[int] = []
        offset = 0
        for name, p in module.named_parameters():
            self.names.append(name)
            self.shapes.append(tuple(p.shape))
            self.offsets.append(offset)
            offset += p.numel()
        self.size = offset  # P, the parameters proper
        self.width = -(-offset // ROW_ALIGN) * ROW_ALIGN  # R

    def unflatten(self, row: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each parameter as a view of ``row`` (R,) (or of (..., R): leading dims kept)."""
        lead = row.shape[:-1]
        return {
            name: row[..., o : o + math.prod(shape)].reshape(*lead, *shape)
            for name, shape, o in zip(self.names, self.shapes, self.offsets, strict=True)
        }

    def flatten(self, params: dict[str, torch.Tensor], out: torch.Tensor) -> torch.Tensor:
        """Write ``params`` (the module's shapes, with leading dims) into ``out`` (..., R)."""
        for name, shape, o in zip(self.names, self.shapes, self.offsets, strict=True):
            out[..., o : o + math.prod(shape)] = params[name].reshape(*out.shape[:-1], -1)
        return out


def initial_rows(module: nn.Module, layout: ParamLayout, rngs: list[np.random.Generator]) -> np.ndarray:
    """``(K, R)`` initial rows, member k's drawn from ``rngs[k]``: torch ``nn.Linear``'s
    initialisation (weights and biases uniform in +-1/sqrt(fan_in)), each linear layer's
    weight drawn as an (in, out) array, then its bias, in module order; other parameters
    (LayerNorm's) keep the module's own initial values. Fig. 2's network so starts where
    the hand-derived learner's did for the same seed."""
    rows = np.zeros((len(rngs), layout.width), dtype=np.float32)
    own = {name: p.detach().cpu().numpy() for name, p in module.named_parameters()}
    linear = {f"{name}.weight" for name, m in module.named_modules() if isinstance(m, nn.Linear)}
    index = {name: i for i, name in enumerate(layout.names)}
    for k, rng in enumerate(rngs):
        for name in layout.names:
            i = index[name]
            o, shape = layout.offsets[i], layout.shapes[i]
            if name in linear:
                n_out, n_in = shape
                bound = 1.0 / np.sqrt(n_in)
                rows[k, o : o + n_in * n_out] = rng.uniform(-bound, bound, (n_in, n_out)).T.ravel()
                bias = name[: -len("weight")] + "bias"
                if bias in index:
                    j = index[bias]
                    rows[k, layout.offsets[j] : layout.offsets[j] + n_out] = rng.uniform(-bound, bound, n_out)
            elif name.endswith(".bias") and name[: -len("bias")] + "weight" in linear:
                continue  # drawn with its weight
            else:
                rows[k, o : o + math.prod(shape)] = own[name].ravel()
    return rows


def member_call(module: nn.Module, layout: ParamLayout) -> Callable[..., Any]:
    """``f(row, *args)``: the module's forward on one member's row (R,); ``vmap`` it for K."""

    def call(row: torch.Tensor, *args: Any) -> Any:
        return functional_call(module, layout.unflatten(row), args)

    return call


def check_observation(module: nn.Module, obs_dim: int) -> None:
    """Refuse a network whose first layer does not take ``obs_dim`` inputs, naming both."""
    first = next((m for m in module.modules() if isinstance(m, nn.Linear)), None)
    if first is not None and first.in_features != obs_dim:
        raise ValueError(
            f"the network's first layer takes {first.in_features} inputs, the observation has {obs_dim}"
        )
