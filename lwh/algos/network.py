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


def initial_rows(
    module: nn.Module, layout: ParamLayout, rngs: list[np.random.Generator], last_init: float | None = None
) -> np.ndarray:
    """``(K, R)`` initial rows, member k's drawn from ``rngs[k]``: torch ``nn.Linear``'s
    initialisation (weights and biases uniform in +-1/sqrt(fan_in)), each linear layer's
    weight drawn as an (in, out) array, then its bias, in module order; other parameters
    (LayerNorm's) keep the module's own initial values. Fig. 2's network so starts where
    the hand-derived learner's did for the same seed. ``last_init``: the last linear
    layer's bound instead (DDPG's 3e-3, Lillicrap et al. 2016)."""
    rows = np.zeros((len(rngs), layout.width), dtype=np.float32)
    own = {name: p.detach().cpu().numpy() for name, p in module.named_parameters()}
    linears = [f"{name}.weight" for name, m in module.named_modules() if isinstance(m, nn.Linear)]
    linear = set(linears)
    index = {name: i for i, name in enumerate(layout.names)}
    for k, rng in enumerate(rngs):
        for name in layout.names:
            i = index[name]
            o, shape = layout.offsets[i], layout.shapes[i]
            if name in linear:
                n_out, n_in = shape
                last = last_init is not None and name == linears[-1]
                bound = last_init if last else 1.0 / np.sqrt(n_in)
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


#: Output squashings of :class:`StackedMLP` by name.
OUTPUTS: dict[str, Callable[[], nn.Module]] = {"linear": nn.Identity, "tanh": nn.Tanh, "sigmoid": nn.Sigmoid}


class StackedMLP:
    """K members' copies of one MLP (:func:`mlp`, then an output squashing): each of the
    module's parameters stacked over the members, a ``(K, *shape)`` leaf tensor (what
    ``torch.func.stack_module_state`` makes), that autograd and a ``torch.optim`` optimizer
    treat as one parameter each. A population's forward pass runs the module's layers in
    order, each linear layer one batched matrix product of the K members' weights (what
    ``vmap`` of ``functional_call`` computes, without eager vmap's per-call cost, which
    doubled DDPGfD's update at its batches of 64); an optimizer step is elementwise, so
    member k's arithmetic is its own. The off-policy learners' networks (DDPGfD's actor and
    critic, POfD's discriminator); :class:`ParamLayout` names each member's parameters.

    Args:
        sizes: widths from input to output.
        rngs: one generator per member (K = len(rngs)); initialisation :func:`initial_rows`.
        out: the output squashing, a key of :data:`OUTPUTS`.
        last_init: the last layer's initial bound (:func:`initial_rows`).
        activation: between layers (:data:`ACTIVATIONS`).
    """

    def __init__(
        self,
        sizes: Sequence[int],
        rngs: list[np.random.Generator],
        out: str = "linear",
        last_init: float | None = None,
        activation: str = "relu",
    ):
        if out not in OUTPUTS:
            raise ValueError(f"out={out!r} is not allowed; choose one of {sorted(OUTPUTS)}")
        self.sizes, self.out, self.members = [int(n) for n in sizes], out, len(rngs)
        self.module = nn.Sequential(*mlp(self.sizes, activation, last_activation=False), OUTPUTS[out]())
        self.layout = ParamLayout(self.module)
        rows = torch.from_numpy(initial_rows(self.module, self.layout, rngs, last_init))
        #: Each parameter of the module, (K, *shape), by name: leaves that require grad.
        self.named = {n: v.clone().requires_grad_() for n, v in self.layout.unflatten(rows).items()}

    @property
    def params(self) -> list[torch.Tensor]:
        """What an optimizer steps: the stacked parameters, in module order."""
        return list(self.named.values())

    def __call__(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """Outputs of (K, B, in) inputs: (K, B, out); with ``member``, that member's network
        alone on (1, B, in)."""
        params = self.named if member is None else {n: p[member : member + 1] for n, p in self.named.items()}
        for name, layer in self.module.named_children():
            if isinstance(layer, nn.Linear):  # x @ W.T + b, every member in one call
                weight, bias = params[f"{name}.weight"], params[f"{name}.bias"]
                x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
            else:  # an activation: elementwise, no parameters
                x = layer(x)
        return x

    def copy(self) -> StackedMLP:
        """A detached copy (a target network)."""
        other = object.__new__(StackedMLP)
        other.sizes, other.out, other.members = list(self.sizes), self.out, self.members
        other.module, other.layout = self.module, self.layout
        other.named = {n: p.detach().clone() for n, p in self.named.items()}
        return other

    def member_state(self, k: int) -> dict[str, np.ndarray]:
        """Member k's parameters by name (numpy copies)."""
        return {n: p.detach()[k].numpy().copy() for n, p in self.named.items()}

    def load_member(self, state: dict[str, Any] | list[Any], k: int) -> None:
        """Load :meth:`member_state` into member k in place; a list (each linear layer's
        weight as (in, out), then its bias: what earlier checkpoints hold) is mapped.

        Raises:
            ValueError: a parameter missing, or of another shape, naming it.
        """
        if isinstance(state, list | tuple):
            state = linear_layers(self.layout, state)
        row = self.layout.unflatten(row_of(self.layout, state))
        with torch.no_grad():
            for n, p in self.named.items():
                p[k] = row[n]

    def finite(self) -> np.ndarray:
        """(K,) whether each member's weights are all finite."""
        ok = np.ones(self.members, dtype=bool)
        for p in self.named.values():
            ok &= np.isfinite(p.detach().reshape(self.members, -1).numpy()).all(axis=1)
        return ok


def adam_member_state(opt: torch.optim.Adam, net: StackedMLP, k: int) -> dict[str, Any]:
    """Member k's Adam moments of ``net`` by parameter name, and the shared step count."""
    out: dict[str, Any] = {"step": 0.0, "exp_avg": {}, "exp_avg_sq": {}}
    for name, p in net.named.items():
        st = opt.state.get(p, {})
        if st:
            out["step"] = float(st["step"])
        for key in ("exp_avg", "exp_avg_sq"):
            out[key][name] = st[key][k].numpy().copy() if st else np.zeros(p.shape[1:], np.float32)
    return out


def adam_load_member(opt: torch.optim.Adam, net: StackedMLP, state: dict[str, Any], k: int) -> None:
    """Restore :func:`adam_member_state` into member k (every member brings the same step);
    an earlier checkpoint's per-layer moments (``{"step", "moments": [...]}``, each layer's
    weight (in, out)) are mapped.

    Raises:
        ValueError: a moment missing, or of another shape, naming it.
    """
    if "moments" in state:  # per layer: a dict of each moment, or None where Adam had not stepped
        layers = state["moments"]
        if all(m is None for m in layers):
            return
        state = {"step": state["step"]} | {
            key: linear_layers(net.layout, [m[key] for m in layers]) for key in ("exp_avg", "exp_avg_sq")
        }
    moments = {key: net.layout.unflatten(row_of(net.layout, state[key])) for key in ("exp_avg", "exp_avg_sq")}
    for name, p in net.named.items():
        st = opt.state[p]
        if not st:
            for key in ("exp_avg", "exp_avg_sq"):
                st[key] = torch.zeros_like(p).detach()
        st["step"] = torch.tensor(float(state["step"]))
        for key in ("exp_avg", "exp_avg_sq"):
            st[key][k] = moments[key][name]


def row_of(layout: ParamLayout, params: dict[str, Any]) -> torch.Tensor:
    """One member's row (R,) from its parameters by name (a checkpoint's).

    Raises:
        ValueError: a parameter missing, or of another shape, naming it.
    """
    row = torch.zeros(layout.width, dtype=torch.float32)
    for name, shape, o in zip(layout.names, layout.shapes, layout.offsets, strict=True):
        if name not in params:
            raise ValueError(f"checkpoint lacks the network parameter {name!r}")
        value = torch.as_tensor(np.asarray(params[name], dtype=np.float32))
        if tuple(value.shape) != shape:
            raise ValueError(
                f"checkpoint parameter {name!r} has shape {tuple(value.shape)}, the network {shape}"
            )
        row[o : o + value.numel()] = value.reshape(-1)
    return row


def linear_layers(layout: ParamLayout, tensors: Sequence[Any]) -> dict[str, np.ndarray]:
    """An MLP's parameters by name from its layers' tensors in order, each layer's weight as
    an (in, out) array (``x @ W``) and then its bias: ``nn.Linear``'s (out, in) weights.

    Raises:
        ValueError: not one tensor for each parameter, or a weight of another shape.
    """
    if len(tensors) != len(layout.names):
        raise ValueError(f"got {len(tensors)} tensors for a network of {len(layout.names)}")
    out = {}
    for name, shape, t in zip(layout.names, layout.shapes, tensors, strict=True):
        a = np.asarray(t, dtype=np.float32)
        a = a.T if name.endswith("weight") and a.ndim == 2 else a
        if a.shape != shape:
            raise ValueError(f"tensor {name!r} of shape {a.shape} for one of {shape}")
        out[name] = np.ascontiguousarray(a)
    return out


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
