"""MLPs of K population members in torch: each layer one batched matrix product.

Member k's weights are row k of each layer's ``(K, in, out)`` tensor, so K members' forward
and backward passes are one call per layer and one optimizer step for all (Adam, weight
decay and Polyak averaging are elementwise, so member k's arithmetic is its own). Used by
the off-policy learners (DDPGfD's actor and critic, POfD's discriminator), whose batches of
64-256 samples are large enough for autograd's per-call cost not to matter.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import torch


class BatchedMLP:
    """K MLPs of the same widths; ReLU between layers, ``out`` after the last.

    Initialisation per member from its own generator, in layer order: torch ``nn.Linear``'s
    (uniform +-1/sqrt(fan_in)) for the hidden layers; the last layer uniform
    +-``last_init`` when given (DDPG's 3e-3, Lillicrap et al. 2016), else ``nn.Linear``'s.

    Args:
        sizes: widths from input to output.
        rngs: one generator per member (K = len(rngs)).
        out: ``"linear"``, ``"tanh"`` or ``"sigmoid"``.
    """

    def __init__(self, sizes: list[int], rngs: list[np.random.Generator], out: str = "linear",
                 last_init: float | None = None):  # fmt: skip
        if out not in ("linear", "tanh", "sigmoid"):
            raise ValueError(f"out={out!r}: choose linear, tanh or sigmoid")
        self.sizes, self.out, self.members = list(sizes), out, len(rngs)
        K = self.members
        weights = [np.empty((K, i, o), np.float32) for i, o in itertools.pairwise(sizes)]
        biases = [np.empty((K, o), np.float32) for o in sizes[1:]]
        for k, rng in enumerate(rngs):
            for layer, (W, b) in enumerate(zip(weights, biases, strict=True)):
                last = layer == len(weights) - 1
                bound = last_init if (last and last_init is not None) else 1.0 / np.sqrt(W.shape[1])
                W[k] = rng.uniform(-bound, bound, W.shape[1:])
                b[k] = rng.uniform(-bound, bound, b.shape[1:])
        self.params: list[torch.Tensor] = []
        for W, b in zip(weights, biases, strict=True):
            self.params += [torch.from_numpy(W).requires_grad_(), torch.from_numpy(b).requires_grad_()]

    def __call__(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """Outputs of (K, B, in) inputs: (K, B, out); with ``member``, that member's network
        alone on (1, B, in)."""
        n = len(self.params) // 2
        params = self.params if member is None else [p[member : member + 1] for p in self.params]
        for i in range(n):
            W, b = params[2 * i], params[2 * i + 1]
            x = torch.baddbmm(b.unsqueeze(1), x, W)
            if i < n - 1:
                x = torch.relu(x)
        if self.out == "tanh":
            return torch.tanh(x)
        if self.out == "sigmoid":
            return torch.sigmoid(x)
        return x

    def copy(self) -> BatchedMLP:
        """A detached copy (a target network)."""
        other = object.__new__(BatchedMLP)
        other.sizes, other.out, other.members = list(self.sizes), self.out, self.members
        other.params = [p.detach().clone() for p in self.params]
        return other

    def member_state(self, k: int) -> list[np.ndarray]:
        """Member k's tensors, as numpy copies."""
        return [p.detach()[k].numpy().copy() for p in self.params]

    def load_member(self, state: list[Any], k: int) -> None:
        """Load :meth:`member_state` into member k in place."""
        if len(state) != len(self.params):
            raise ValueError(f"got {len(state)} tensors for a network of {len(self.params)}")
        with torch.no_grad():
            for p, s in zip(self.params, state, strict=True):
                s = torch.as_tensor(np.asarray(s, dtype=np.float32))
                if s.shape != p.shape[1:]:
                    raise ValueError(f"tensor of shape {tuple(s.shape)} for one of {tuple(p.shape[1:])}")
                p[k] = s

    def finite(self) -> np.ndarray:
        """(K,) whether each member's weights are all finite."""
        with torch.no_grad():
            ok = torch.ones(self.members, dtype=torch.bool)
            for p in self.params:
                ok &= torch.isfinite(p.reshape(self.members, -1)).all(dim=1)
        return ok.numpy()


def adam_member_state(opt: torch.optim.Adam, params: list[torch.Tensor], k: int) -> dict[str, Any]:
    """Member k's Adam moments (and the shared step count) of ``params``."""
    out: dict[str, Any] = {"step": 0.0, "moments": []}
    for p in params:
        st = opt.state.get(p, {})
        if not st:
            out["moments"].append(None)
            continue
        out["step"] = float(st["step"])
        out["moments"].append({key: v[k].numpy().copy() for key, v in st.items() if key != "step"})
    return out


def adam_load_member(
    opt: torch.optim.Adam, params: list[torch.Tensor], state: dict[str, Any], k: int
) -> None:
    """Restore :func:`adam_member_state` into member k (every member brings the same step)."""
    for p, moments in zip(params, state["moments"], strict=True):
        if moments is None:
            continue
        st = opt.state[p]
        if not st:
            st["step"] = torch.tensor(0.0)
            for key in moments:
                st[key] = torch.zeros_like(p)
        st["step"] = torch.tensor(float(state["step"]))
        for key, v in moments.items():
            st[key][k] = torch.as_tensor(np.asarray(v))
