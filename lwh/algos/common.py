"""Pieces shared by the learners: MLP builder, Gaussian helpers, GAE."""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


def mlp(sizes: list[int], activation: type[nn.Module] = nn.LeakyReLU, **act_kwargs: float) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` after each one."""
    layers: list[nn.Module] = []
    for n_in, n_out in itertools.pairwise(sizes):
        layers += [nn.Linear(n_in, n_out), activation(**act_kwargs)]
    return nn.Sequential(*layers)


def gaussian_product(
    mu_theta: torch.Tensor, var_theta: torch.Tensor, mu_h: torch.Tensor, var_h: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance of the normalised product of two diagonal Gaussians (eq. 22-24).

    ``var_b = var_h var_theta / (var_h + var_theta)``,
    ``mu_b = (var_theta mu_h + var_h mu_theta) / (var_theta + var_h)``.
    """
    total = var_theta + var_h
    return (var_theta * mu_h + var_h * mu_theta) / total, var_h * var_theta / total


def gaussian_log_prob(x: torch.Tensor, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """Log density of a diagonal Gaussian, summed over the last axis."""
    return (-0.5 * ((x - mu) ** 2 / var + torch.log(var) + LOG_2PI)).sum(-1)


def gaussian_entropy(var: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian, summed over the last axis."""
    return (0.5 * (torch.log(var) + LOG_2PI + 1.0)).sum(-1)


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    episode_end: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """Generalised advantage estimates over a (T, N) segment.

    Args:
        rewards, values: (T, N) r_t and V(s_t).
        next_values: (T, N) the value to bootstrap from after step t: V(s_{t+1}) inside an
            episode, V(final observation) at a truncation, 0 at a true terminal. Bootstrap on
            truncation, not on termination: the two differ only here.
        episode_end: (T, N) bool, True where an episode ended at step t (either way); the
            recursion does not cross it.

    Returns:
        (T, N) advantages; value targets are ``advantages + values``.
    """
    deltas = rewards + gamma * next_values - values
    carry = gamma * lam * (~episode_end).to(rewards.dtype)
    adv = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + carry[t] * running
        adv[t] = running
    return adv
