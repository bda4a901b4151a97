"""LwH: learning with a non-expert helper (Sec. III-B, Algorithm 1), and A3C as its
no-prior special case.

Reads top to bottom: config, network (Fig. 2), prior schedule (eq. 25), behaviour policy
(eq. 18, 22-24), loss (eq. 19, released-code form), update.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from lwh.algos.common import gae, gaussian_entropy, gaussian_log_prob, gaussian_product, mlp


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LwHConfig:
    """Hyperparameters (Table II) and the SPEC section 4 switches.

    Attributes:
        use_prior: False gives A3C (behaviour policy = learned policy).
        decay_target: the prior's ``variance`` (released code) or ``std`` (the paper's
            wording) is multiplied by ``1 + beta * (t - 1)``.
        decay_clock: ``worker``: t counts the steps of one worker, T / J (released code);
            ``global``: t counts all steps T.
        logprob: the policy gradient uses log pi_b (``behaviour``, released code) or
            log pi_theta (``learned``, eq. 19 as printed).
        minibatches: optimizer steps per synchronous rollout of J segments (sync runner);
            J makes one step per worker segment, as many as A3C.
    """

    lr: float = 1e-4
    t_max: int = 20
    gamma: float = 0.99
    gae_lambda: float = 1.0
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    amsgrad: bool = True
    max_grad_norm: float = 0.0  # 0: no clipping (released code)
    use_prior: bool = True
    sigma_h: float = 0.4
    sigma_is_variance: bool = False
    beta: float = 5e-5
    decay_target: str = "variance"
    decay_clock: str = "worker"
    logprob: str = "behaviour"
    minibatches: int = 16

    def __post_init__(self) -> None:
        choices = {
            "decay_target": ("variance", "std"),
            "decay_clock": ("worker", "global"),
            "logprob": ("behaviour", "learned"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ValueError(f"algo.{key}={getattr(self, key)!r}; allowed: {list(allowed)}")
        if self.sigma_h < 0 or self.beta < 0:
            raise ValueError(f"sigma_h and beta must be >= 0, got {self.sigma_h}, {self.beta}")


# ---------------------------------------------------------------------------- network
class ActorCritic(nn.Module):
    """Fig. 2 (released code): one trunk 256-256-128-128 with LeakyReLU(0.1) and three heads:
    value; mean = softsign; variance = 0.5 * (softsign + 1) + 1e-5."""

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: tuple[int, ...] = (256, 256, 128, 128)):
        super().__init__()
        self.act_dim = act_dim
        self.trunk = mlp([obs_dim, *hidden], nn.LeakyReLU, negative_slope=0.1)
        # The three heads as one layer (value | mean | variance): the same functions and the
        # same initialisation as three separate layers, one matrix product fewer twice over.
        self.heads = nn.Linear(hidden[-1], 1 + 2 * act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Value (B,), mean (B, A) and variance (B, A) of the learned policy."""
        # Functional calls skip nn.Module dispatch, which dominates at these batch sizes.
        z = obs
        for layer in self.trunk[::2]:
            z = nn.functional.leaky_relu(nn.functional.linear(z, layer.weight, layer.bias), 0.1)
        out = nn.functional.linear(z, self.heads.weight, self.heads.bias)
        a = self.act_dim
        squashed = nn.functional.softsign(out[:, 1:])
        return out[:, 0], squashed[:, :a], 0.5 * (squashed[:, a:] + 1.0) + 1e-5


def numpy_weights(model: ActorCritic) -> list[tuple[np.ndarray, np.ndarray]]:
    """A float32 numpy copy of the network's layers (W transposed, b), for fast acting."""
    layers = [*model.trunk[::2], model.heads]
    return [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in layers]


def numpy_forward(
    weights: list[tuple[np.ndarray, np.ndarray]], obs: np.ndarray, act_dim: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ActorCritic.forward`` in numpy: value (B,), mean and variance (B, A).

    Acting with small batches costs a fraction of a torch call; the update still uses torch.
    """
    z = obs
    for w, b in weights[:-1]:
        z = z @ w + b
        z = np.maximum(z, 0.1 * z)  # LeakyReLU(0.1)
    w, b = weights[-1]
    out = z @ w + b
    squashed = out[:, 1:] / (1.0 + np.abs(out[:, 1:]))  # softsign
    return out[:, 0], squashed[:, :act_dim], 0.5 * (squashed[:, act_dim:] + 1.0) + 1e-5


# --------------------------------------------------------------------- prior schedule
def prior_variance_scale(cfg: LwHConfig, global_steps: int, num_workers: int) -> float:
    """Factor on the prior's variance after ``global_steps`` env steps (eq. 25, released code).

    The prior's variance (or standard deviation, ``decay_target="std"``) is multiplied by
    ``1 + beta * (t - 1)``, t = steps of one worker (T / J) or all steps (T).
    """
    t = global_steps / num_workers if cfg.decay_clock == "worker" else float(global_steps)
    factor = 1.0 + cfg.beta * max(t - 1.0, 0.0)
    return factor if cfg.decay_target == "variance" else factor * factor


# -------------------------------------------------------------------- behaviour policy
class Behaviour(NamedTuple):
    """The behaviour Gaussian pi_b and the learned one pi_theta, per sample."""

    value: torch.Tensor  # (B,)
    mu_theta: torch.Tensor  # (B, A)
    var_theta: torch.Tensor
    mu_b: torch.Tensor
    var_b: torch.Tensor


def behaviour(
    model: ActorCritic, obs: torch.Tensor, prior_mu: torch.Tensor | None, prior_var: torch.Tensor | None
) -> Behaviour:
    """pi_b proportional to pi_theta * pi_h (eq. 18); pi_b = pi_theta without a prior (A3C)."""
    value, mu, var = model(obs)
    if prior_mu is None or prior_var is None:
        return Behaviour(value, mu, var, mu, var)
    mu_b, var_b = gaussian_product(mu, var, prior_mu, prior_var)
    return Behaviour(value, mu, var, mu_b, var_b)


# -------------------------------------------------------------------------- loss
class Segment(NamedTuple):
    """A (T, N) rollout segment with its targets (computed at collection time)."""

    obs: torch.Tensor  # (T, N, D)
    actions: torch.Tensor  # (T, N, A) unclipped samples
    prior_mu: torch.Tensor | None  # (T, N, A)
    prior_var: torch.Tensor | None  # (T, N, A)
    advantages: torch.Tensor  # (T, N) GAE of pi_b
    returns: torch.Tensor  # (T, N) value targets


def segment_targets(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    episode_end: torch.Tensor,
    cfg: LwHConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and value targets of a segment (Algorithm 1 l.14), from the values the
    collecting policy predicted, as the A3C worker computes them."""
    adv = gae(rewards, values, next_values, episode_end, cfg.gamma, cfg.gae_lambda)
    return adv, adv + values


def lwh_loss(
    model: ActorCritic, seg: Segment, cfg: LwHConfig, columns: slice | None = None
) -> tuple[torch.Tensor, dict[str, float]]:
    """The released code's loss over a segment: sums over samples (no means).

    ``policy = -sum(log pi_b(a|s) * A) - entropy_coef * sum(H(pi_theta))``,
    ``value = 0.5 * sum((R - V)^2)``, ``total = policy + value_coef * value``.
    """
    cols = columns if columns is not None else slice(None)
    obs = seg.obs[:, cols]
    T, N = obs.shape[:2]
    flat = obs.reshape(T * N, -1)
    pm = None if seg.prior_mu is None else seg.prior_mu[:, cols].reshape(T * N, -1)
    pv = None if seg.prior_var is None else seg.prior_var[:, cols].reshape(T * N, -1)
    out = behaviour(model, flat, pm, pv)
    adv = seg.advantages[:, cols].reshape(-1)
    returns = seg.returns[:, cols].reshape(-1)
    actions = seg.actions[:, cols].reshape(T * N, -1)
    if cfg.logprob == "behaviour":
        logp = gaussian_log_prob(actions, out.mu_b, out.var_b)
    else:
        logp = gaussian_log_prob(actions, out.mu_theta, out.var_theta)
    entropy = gaussian_entropy(out.var_theta)
    policy_loss = -(logp * adv).sum() - cfg.entropy_coef * entropy.sum()
    value_loss = 0.5 * ((returns - out.value) ** 2).sum()
    total = policy_loss + cfg.value_coef * value_loss
    info = {
        "loss/policy": float(policy_loss.detach()),
        "loss/value": float(value_loss.detach()),
        "loss/entropy": float(entropy.detach().mean()),
    }
    return total, info


# -------------------------------------------------------------------------- update
def make_optimizer(model: nn.Module, cfg: LwHConfig) -> torch.optim.Adam:
    """Adam with amsgrad (released code)."""
    # fused: one kernel for all parameters (much cheaper than per-tensor steps on small nets).
    return torch.optim.Adam(model.parameters(), lr=cfg.lr, amsgrad=cfg.amsgrad, fused=True)


def update(
    model: ActorCritic, optimizer: torch.optim.Optimizer, seg: Segment, cfg: LwHConfig
) -> dict[str, float]:
    """Optimizer steps on a segment of N env columns, split into ``cfg.minibatches`` groups
    of columns (each column is one worker's t_max-step segment, as in A3C)."""
    n = seg.obs.shape[1]
    groups = max(1, min(cfg.minibatches, n))
    bounds = np.linspace(0, n, groups + 1).astype(int)
    infos: list[dict[str, float]] = []
    for lo, hi in itertools.pairwise(bounds):
        loss, info = lwh_loss(model, seg, cfg, slice(lo, hi))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
        optimizer.step()
        infos.append(info)
    return {k: float(np.mean([i[k] for i in infos])) for k in infos[0]}
