"""The actor-critic network of Fig. 2 in numpy: one flat parameter vector, a hand-written
backward pass, and per-segment gradients as batched matrix products.

Why not autograd: the learner takes one optimizer step per 20-sample worker segment (A3C's
count), and at 20 samples a torch forward, backward and step is dominated by per-call
overhead (about 1.4 ms here, against ~0.4 ms for the same arithmetic in numpy). The
network is small and fixed, so its backward pass is a dozen lines; ``tests/test_learner.py``
checks it against torch autograd.

Layout: layer i holds ``W_i`` as an ``(in, out)`` view and ``b_i`` as an ``(out,)`` view of
:attr:`ActorCritic.flat`; an optimizer that updates ``flat`` in place updates the network.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np

#: Fig. 2 (released code): the trunk's widths.
HIDDEN = (256, 256, 128, 128)
#: LeakyReLU's negative slope.
SLOPE = np.float32(0.1)
#: Floor of the policy's variance.
VAR_FLOOR = np.float32(1e-5)


class Heads(NamedTuple):
    """The three heads of a batch: value (B,), mean and variance (B, A)."""

    value: np.ndarray
    mu: np.ndarray
    var: np.ndarray


class ForwardCache(NamedTuple):
    """What the backward pass needs: each layer's input and LeakyReLU slope, and the output."""

    inputs: list[np.ndarray]  # layer i's input, (B, in_i)
    positive: list[np.ndarray]  # where layers 0..L-2's pre-activation is > 0, (B, out_i) bool
    out: np.ndarray  # (B, 1 + 2A): value | mean pre-activation | variance pre-activation


def layer_sizes(obs_dim: int, act_dim: int = 2, hidden: tuple[int, ...] = HIDDEN) -> list[int]:
    """Widths from the observation to the heads (value | mean | variance)."""
    return [obs_dim, *hidden, 1 + 2 * act_dim]


def num_params(sizes: list[int]) -> int:
    """Number of weights and biases of an MLP with these widths."""
    return sum(n_in * n_out + n_out for n_in, n_out in itertools.pairwise(sizes))


def split_heads(out: np.ndarray, act_dim: int = 2) -> Heads:
    """value = out[:, 0]; mean = softsign; variance = 0.5 * (softsign + 1) + 1e-5 (Fig. 2)."""
    squashed = out[:, 1:] / (1.0 + np.abs(out[:, 1:]))
    return Heads(out[:, 0], squashed[:, :act_dim], 0.5 * (squashed[:, act_dim:] + 1.0) + VAR_FLOOR)


def heads_backward(out: np.ndarray, d_value: np.ndarray, d_mu: np.ndarray, d_var: np.ndarray) -> np.ndarray:
    """Gradient with respect to ``out`` from gradients with respect to the three heads.

    softsign'(x) = 1 / (1 + |x|)^2; the variance head adds a factor 0.5.
    """
    act_dim = d_mu.shape[1]
    d_out = np.empty_like(out)
    d_out[:, 0] = d_value
    dsoft = 1.0 / np.square(1.0 + np.abs(out[:, 1:]))
    d_out[:, 1 : 1 + act_dim] = d_mu * dsoft[:, :act_dim]
    d_out[:, 1 + act_dim :] = 0.5 * d_var * dsoft[:, act_dim:]
    return d_out


class ActorCritic:
    """Fig. 2 (released code): one trunk 256-256-128-128 with LeakyReLU(0.1) and three heads
    (value; mean = softsign; variance = 0.5 * (softsign + 1) + 1e-5), in one float32 vector.

    Initialisation is torch ``nn.Linear``'s: weights and biases uniform in +-1/sqrt(fan_in).

    Args:
        obs_dim: observation size.
        rng: generator of the initial weights.
        flat: an existing parameter vector to use in place (shared memory, say); its values
            are kept and ``rng`` is ignored.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int = 2,
        hidden: tuple[int, ...] = HIDDEN,
        rng: np.random.Generator | None = None,
        flat: np.ndarray | None = None,
    ):
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.sizes = layer_sizes(obs_dim, act_dim, hidden)
        self.num_params = num_params(self.sizes)
        if flat is None:
            self.flat = np.zeros(self.num_params, dtype=np.float32)
        else:
            if flat.shape != (self.num_params,) or flat.dtype != np.float32:
                raise ValueError(
                    f"flat must be float32 of shape ({self.num_params},), got {flat.dtype} {flat.shape}"
                )
            self.flat = flat
        # Offsets of each layer's (W, b) in the flat vector.
        self.slices: list[tuple[slice, slice]] = []
        offset = 0
        for n_in, n_out in itertools.pairwise(self.sizes):
            w = slice(offset, offset + n_in * n_out)
            b = slice(w.stop, w.stop + n_out)
            self.slices.append((w, b))
            offset = b.stop
        self.layers = [
            (self.flat[w].reshape(n_in, n_out), self.flat[b])
            for (w, b), (n_in, n_out) in zip(self.slices, itertools.pairwise(self.sizes), strict=True)
        ]
        if flat is None:
            rng = rng if rng is not None else np.random.default_rng()
            for W, bias in self.layers:
                bound = 1.0 / np.sqrt(W.shape[0])
                W[:] = rng.uniform(-bound, bound, W.shape)
                bias[:] = rng.uniform(-bound, bound, bias.shape)
        self._grad_buffers: dict[int, np.ndarray] = {}

    # ---------------------------------------------------------------------- forward
    def forward(self, obs: np.ndarray) -> Heads:
        """Heads of a batch of observations (B, obs_dim), for acting and evaluation."""
        z = obs
        for W, b in self.layers[:-1]:
            z = z @ W
            z += b
            z = np.maximum(z, SLOPE * z)  # LeakyReLU(0.1)
        W, b = self.layers[-1]
        out = z @ W
        out += b
        return split_heads(out, self.act_dim)

    def forward_train(self, obs: np.ndarray) -> ForwardCache:
        """Forward pass that keeps what :meth:`backward` needs."""
        inputs, positive = [obs], []
        z = obs
        for W, b in self.layers[:-1]:
            z = z @ W
            z += b
            positive.append(z > 0.0)
            z = np.maximum(z, SLOPE * z)  # LeakyReLU(0.1)
            inputs.append(z)
        W, b = self.layers[-1]
        out = z @ W
        out += b
        return ForwardCache(inputs, positive, out)

    # --------------------------------------------------------------------- backward
    def backward(self, cache: ForwardCache, d_out: np.ndarray, groups: int = 1) -> np.ndarray:
        """Gradients of the loss with respect to :attr:`flat`, one row per group of samples.

        The batch is ``groups`` consecutive blocks of equal size (one worker segment each);
        row g is the gradient of the loss summed over block g alone. Activations flow back
        through the whole batch at once; only the weight gradients are kept per block, as
        batched matrix products ``(G, in, R) @ (G, R, out)``.

        Args:
            cache: :meth:`forward_train` of the batch.
            d_out: (B, 1 + 2A) gradient of the loss with respect to the network's output.
            groups: G, which must divide B.

        Returns:
            (G, num_params) float32; a buffer reused by the next call with the same G.
        """
        B = d_out.shape[0]
        if B % groups:
            raise ValueError(f"{groups} groups do not divide a batch of {B}")
        rows = B // groups
        grads = self._grad_buffers.get(groups)
        if grads is None:
            grads = self._grad_buffers[groups] = np.empty((groups, self.num_params), dtype=np.float32)
        d = d_out.astype(np.float32, copy=False)
        for i in range(len(self.layers) - 1, -1, -1):
            (w_sl, b_sl), (W, _) = self.slices[i], self.layers[i]
            n_in, n_out = W.shape
            z = cache.inputs[i]
            d3 = d.reshape(groups, rows, n_out)
            np.matmul(
                z.reshape(groups, rows, n_in).transpose(0, 2, 1),
                d3,
                out=grads[:, w_sl].reshape(groups, n_in, n_out),
            )
            np.sum(d3, axis=1, out=grads[:, b_sl])
            if i > 0:
                # d @ W.T computed as (W @ d.T).T: the faster BLAS layout at small batches.
                dz = (W @ d.T).T
                # LeakyReLU': 1 where the pre-activation was positive, 0.1 elsewhere
                # (a masked copy is several times cheaper than np.where on these sizes).
                d = dz * SLOPE
                np.copyto(d, dz, where=cache.positive[i - 1])
        return grads

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, np.ndarray]:
        """The parameter vector (a copy)."""
        return {"flat": self.flat.copy()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Load a :meth:`state_dict` in place (views stay valid)."""
        flat = np.asarray(state["flat"], dtype=np.float32)
        if flat.shape != self.flat.shape:
            raise ValueError(f"checkpoint has {flat.size} parameters, the network {self.flat.size}")
        self.flat[:] = flat
