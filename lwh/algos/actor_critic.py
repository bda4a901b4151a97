"""The actor-critic network of Fig. 2, for K members (a population of runs) at once: one
(K, P) parameter array, a hand-written backward pass, and per-segment gradients as batched
matrix products. One implementation for every engine: the parameters are a numpy array or a
torch tensor (on any device), and each operation takes its library from them
(``lwh.engine``; the buffer writes are ``lwh.engine.ops``).

Why not autograd: the learner takes one optimizer step per 20-sample worker segment (A3C's
count), and at 20 samples a torch forward, backward and step is dominated by per-call
overhead (about 1.4 ms here, against ~0.4 ms for the same arithmetic in numpy). The
network is small and fixed, so its backward pass is a dozen lines; ``tests/test_learner.py``
checks it against torch autograd.

Layout: layer i holds ``W_i`` as a ``(K, in, out)`` view and ``b_i`` as a ``(K, out)`` view
of :attr:`ActorCritic.flat`, one row per member; an optimizer that updates ``flat`` in place
updates the network.
"""

from __future__ import annotations

import itertools
from typing import Any, NamedTuple

import numpy as np

from lwh.engine import NUMPY, Engine, namespace, to_numpy
from lwh.engine.ops import backward_ops, reshape_view, shares_memory

#: Fig. 2 (released code): the trunk's widths.
HIDDEN = (256, 256, 128, 128)
#: LeakyReLU's negative slope.
SLOPE = np.float32(0.1)
#: Floor of the policy's variance.
VAR_FLOOR = np.float32(1e-5)


class Heads(NamedTuple):
    """The three heads of a batch: value (..., B), mean and variance (..., B, A)."""

    value: np.ndarray
    mu: np.ndarray
    var: np.ndarray


class ForwardCache(NamedTuple):
    """What the backward pass needs: each layer's input and LeakyReLU slope, and the output."""

    inputs: list[np.ndarray]  # layer i's input, (K, B, in_i)
    positive: list[np.ndarray]  # where layers 0..L-2's pre-activation is > 0, (K, B, out_i) bool
    out: np.ndarray  # (K, B, 1 + 2A): value | mean pre-activation | variance pre-activation


def layer_sizes(obs_dim: int, act_dim: int = 2, hidden: tuple[int, ...] = HIDDEN) -> list[int]:
    """Widths from the observation to the heads (value | mean | variance)."""
    return [obs_dim, *hidden, 1 + 2 * act_dim]


def num_params(sizes: list[int]) -> int:
    """Number of weights and biases of an MLP with these widths."""
    return sum(n_in * n_out + n_out for n_in, n_out in itertools.pairwise(sizes))


def padded_size(num: int) -> int:
    """A member's row width: ``num`` rounded up to a multiple of 64 floats. Vectorised
    kernels (the fused Adam step) treat a remainder shorter than their vector width in a
    scalar loop whose rounding differs; with every row a whole number of vectors, a
    member's arithmetic is the same alone and in a population of any size."""
    return -(-num // 64) * 64


def split_heads(out: np.ndarray, act_dim: int | None = None) -> Heads:
    """value = out[..., 0]; mean = softsign; variance = 0.5 * (softsign + 1) + 1e-5 (Fig. 2).
    ``act_dim`` defaults to what ``out`` holds, ``(width - 1) / 2``."""
    if act_dim is None:
        act_dim = (out.shape[-1] - 1) // 2
    xp = namespace(out)
    squashed = out[..., 1:] / (1.0 + xp.abs(out[..., 1:]))
    return Heads(out[..., 0], squashed[..., :act_dim], 0.5 * (squashed[..., act_dim:] + 1.0) + VAR_FLOOR)


def heads_backward(out: np.ndarray, d_value: np.ndarray, d_mu: np.ndarray, d_var: np.ndarray) -> np.ndarray:
    """Gradient with respect to ``out`` from gradients with respect to the three heads.

    softsign'(x) = 1 / (1 + |x|)^2; the variance head adds a factor 0.5.
    """
    xp = namespace(out)
    act_dim = d_mu.shape[-1]
    d_out = xp.empty_like(out)
    d_out[..., 0] = d_value
    dsoft = 1.0 / xp.square(1.0 + xp.abs(out[..., 1:]))
    d_out[..., 1 : 1 + act_dim] = d_mu * dsoft[..., :act_dim]
    d_out[..., 1 + act_dim :] = 0.5 * d_var * dsoft[..., act_dim:]
    return d_out


class ActorCritic:
    """Fig. 2 (released code) for K members at once: one trunk 256-256-128-128 with
    LeakyReLU(0.1) and three heads (value; mean = softsign; variance = 0.5 * (softsign + 1)
    + 1e-5), each member's weights one row of a (K, P) float32 array.

    A population of runs trains K networks with the same shapes: every layer is one batched
    matrix product over the members, ``(K, B, in) @ (K, in, out)``, so the per-call costs
    (Python, dispatch) are paid once per population. A single run is K = 1.

    Initialisation is torch ``nn.Linear``'s: weights and biases uniform in +-1/sqrt(fan_in),
    member k's drawn from ``rngs[k]`` in layer order (what the same generator gives alone).

    Each row is :func:`padded_size` wide; the columns past the P parameters stay zero
    (their gradient is zero). :attr:`params` is the (K, P) view of the parameters proper.

    Args:
        obs_dim: observation size.
        rng: generator of a single member's initial weights (K = 1).
        rngs: one generator per member (K = len(rngs)).
        flat: an existing parameter array to use in place (shared memory, say), (K, R) or
            (R,) for one member with R >= P, a numpy array or a torch tensor; its values
            are kept and the generators are ignored.
        engine: where new parameters live (drawn on the host from the generators, then
            copied there); with ``flat``, the engine is ``flat``'s.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int = 2,
        hidden: tuple[int, ...] = HIDDEN,
        rng: np.random.Generator | None = None,
        flat: np.ndarray | None = None,
        rngs: list[np.random.Generator] | None = None,
        engine: Engine = NUMPY,
    ):
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, hidden
        self.sizes = layer_sizes(obs_dim, act_dim, hidden)
        self.num_params = num_params(self.sizes)
        if flat is None:
            rngs = rngs if rngs is not None else [rng if rng is not None else np.random.default_rng()]
            host = np.zeros((len(rngs), padded_size(self.num_params)), dtype=np.float32)
            _initialise(host, self.sizes, rngs)
            self.flat = host if engine.is_numpy else engine.asarray(host)
        else:
            xp = namespace(flat)
            if flat.dtype != xp.float32 or flat.ndim not in (1, 2) or flat.shape[-1] < self.num_params:
                raise ValueError(
                    f"flat must be float32 of shape (K, R) or (R,) with R >= {self.num_params}, "
                    f"got {flat.dtype} {tuple(flat.shape)}"
                )
            self.flat = flat.reshape(-1, flat.shape[-1])
            if not shares_memory(self.flat, flat):
                raise ValueError("flat must be contiguous (it is used in place)")
        self.xp = namespace(self.flat)
        self._ops = backward_ops(self.flat)
        self.members = self.flat.shape[0]
        self.params = self.flat[:, : self.num_params]
        self.slices = layer_slices(self.sizes)
        self.layers = _layer_views(self.flat, self.slices, self.sizes)
        self._grad_buffers: dict[int, tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]] = {}

    def member(self, k: int) -> ActorCritic:
        """Member k alone (K = 1), a view of its row: it sees later updates."""
        return ActorCritic(self.obs_dim, self.act_dim, self.hidden, flat=self.flat[k : k + 1])

    # ---------------------------------------------------------------------- forward
    def forward(self, obs: np.ndarray) -> Heads:
        """Heads of a batch of observations (K, B, obs_dim), for acting and evaluation."""
        xp, slope = self.xp, self._slope
        z = obs
        for W, b in self.layers[:-1]:
            z = xp.matmul(z, W)
            z += b[:, None, :]
            z = xp.maximum(z, slope * z)  # LeakyReLU(0.1)
        W, b = self.layers[-1]
        out = xp.matmul(z, W)
        out += b[:, None, :]
        return split_heads(out, self.act_dim)

    @property
    def _slope(self) -> float | np.float32:
        """LeakyReLU's slope as this engine multiplies by it (both round it to float32)."""
        return SLOPE if self.xp is np else float(SLOPE)

    def forward_train(self, obs: np.ndarray) -> ForwardCache:
        """Forward pass of (K, B, obs_dim) that keeps what :meth:`backward` needs."""
        xp, slope = self.xp, self._slope
        inputs, positive = [obs], []
        z = obs
        for W, b in self.layers[:-1]:
            z = xp.matmul(z, W)
            z += b[:, None, :]
            positive.append(z > 0.0)
            z = xp.maximum(z, slope * z)  # LeakyReLU(0.1)
            inputs.append(z)
        W, b = self.layers[-1]
        out = xp.matmul(z, W)
        out += b[:, None, :]
        return ForwardCache(inputs, positive, out)

    # --------------------------------------------------------------------- backward
    def _buffers(self, groups: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """A (G, K, P) gradient buffer and, per layer, views of its (W, b) blocks."""
        if groups not in self._grad_buffers:
            G, K, xp = groups, self.members, self.xp
            grads = xp.zeros((G, K, self.flat.shape[1]), dtype=xp.float32, device=_device(self.flat))
            views = []  # the padding columns stay 0
            for (w, b), (n_in, n_out) in zip(self.slices, itertools.pairwise(self.sizes), strict=True):
                # A copy would silently drop the gradients: reshape_view refuses one.
                views.append((reshape_view(grads[:, :, w], (G, K, n_in, n_out)), grads[:, :, b]))
            self._grad_buffers[groups] = (grads, views)
        return self._grad_buffers[groups]

    def backward(self, cache: ForwardCache, d_out: np.ndarray, groups: int = 1) -> np.ndarray:
        """Gradients of the loss with respect to :attr:`flat`, per group of samples and member.

        Each member's batch is ``groups`` consecutive blocks of equal size (one worker
        segment each); entry (g, k) is the gradient of member k's loss summed over its block
        g alone. Activations flow back through the whole batch at once; only the weight
        gradients are kept per block, as batched matrix products ``(in, R) @ (R, out)``.

        Args:
            cache: :meth:`forward_train` of the batch.
            d_out: (K, B, 1 + 2A) gradient of the loss with respect to the network's output.
            groups: G, which must divide B.

        Returns:
            (G, K, R) float32 (rows as wide as :attr:`flat`'s); a buffer reused by the next
            call with the same G.
        """
        K, B = d_out.shape[:2]
        if B % groups:
            raise ValueError(f"{groups} groups do not divide a batch of {B}")
        if self.members != K:
            raise ValueError(f"d_out has {K} members, the network {self.members}")
        G, rows, xp, slope, op = groups, B // groups, self.xp, self._slope, self._ops
        grads, views = self._buffers(groups)
        d = xp.astype(d_out, xp.float32, copy=False)
        for i in range(len(self.layers) - 1, -1, -1):
            W = self.layers[i][0]
            n_in, n_out = W.shape[1:]
            gw, gb = views[i]
            z = cache.inputs[i]
            dg = op.permute(d.reshape(K, G, rows, n_out), 1, 0, 2, 3)  # (G, K, R, out)
            op.matmul_into(op.permute(z.reshape(K, G, rows, n_in), 1, 0, 3, 2), dg, gw)
            op.sum_into(dg, 2, gb)
            if i > 0:
                # d @ W.T computed as (W @ d.T).T: the faster BLAS layout at small batches.
                dz = op.permute(op.matmul(W, op.permute(d, 0, 2, 1)), 0, 2, 1)
                # LeakyReLU': 1 where the pre-activation was positive, 0.1 elsewhere
                # (a masked copy is several times cheaper than np.where on these sizes).
                d = dz * slope
                op.copy_where(d, dz, cache.positive[i - 1])
        return grads

    # ------------------------------------------------------------------ state
    def state_dict(self, k: int = 0) -> dict[str, np.ndarray]:
        """Member k's parameter vector (a numpy copy, P values, on every engine): a single
        run's checkpoint entry."""
        return {"flat": np.array(to_numpy(self.params[k]))}

    def load_state_dict(self, state: dict[str, np.ndarray], k: int = 0) -> None:
        """Load a :meth:`state_dict` into member k in place (views stay valid)."""
        flat = np.asarray(to_numpy(state["flat"]), dtype=np.float32)
        if flat.shape != (self.num_params,):
            raise ValueError(f"checkpoint has {flat.size} parameters, the network {self.num_params}")
        self.params[k] = flat if self.xp is np else self.xp.asarray(flat, device=_device(self.flat))

    def finite(self) -> np.ndarray:
        """(K,) whether each member's parameters are all finite (host booleans)."""
        return np.asarray(to_numpy(self.xp.all(self.xp.isfinite(self.params), axis=1)))


def _initialise(flat: np.ndarray, sizes: list[int], rngs: list[np.random.Generator]) -> None:
    """torch ``nn.Linear``'s initialisation of each member's row, from its own generator."""
    slices = layer_slices(sizes)
    for k, member_rng in enumerate(rngs):
        for W, bias in _layer_views(flat, slices, sizes):
            bound = 1.0 / np.sqrt(W.shape[1])
            W[k] = member_rng.uniform(-bound, bound, W.shape[1:])
            bias[k] = member_rng.uniform(-bound, bound, bias.shape[1:])


def layer_slices(sizes: list[int]) -> list[tuple[slice, slice]]:
    """Offsets of each layer's (W, b) in a member's row."""
    slices, offset = [], 0
    for n_in, n_out in itertools.pairwise(sizes):
        w = slice(offset, offset + n_in * n_out)
        b = slice(w.stop, w.stop + n_out)
        slices.append((w, b))
        offset = b.stop
    return slices


def _layer_views(flat: Any, slices: list[tuple[slice, slice]], sizes: list[int]) -> list[tuple[Any, Any]]:
    """Each layer's ``(W (K, in, out), b (K, out))`` as views of ``flat``'s rows."""
    K = flat.shape[0]
    return [
        (reshape_view(flat[:, w], (K, n_in, n_out)), flat[:, b])
        for (w, b), (n_in, n_out) in zip(slices, itertools.pairwise(sizes), strict=True)
    ]


def _device(x: Any) -> Any:
    return "cpu" if isinstance(x, np.ndarray) else x.device
