"""The on-policy losses as functions of one member's network heads and batch; autograd
takes their gradients (``lwh.algos.learner``), ``torch.func.vmap`` runs them for K members.

A batch is a dict of one member's tensors, (B, ...) each: ``obs``, ``actions`` (the
unclipped samples), ``advantages``, ``returns``, with a prior ``prior_mu`` and
``prior_var`` (its variance after decay), and for PPO ``old_logp`` (float64, the collecting
policy's log-density). Every loss returns its scalar (sums over samples, no means, as the
released code) and its metrics, float64 scalars.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from lwh.algos.network import Heads

LOG_2PI = math.log(2.0 * math.pi)


def gaussian_product(
    mu_theta: torch.Tensor, var_theta: torch.Tensor, mu_h: torch.Tensor, var_h: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance of the normalised product of two diagonal Gaussians (eq. 22-24):
    ``var_b = var_h var_theta / (var_h + var_theta)``,
    ``mu_b = (var_theta mu_h + var_h mu_theta) / (var_theta + var_h)``."""
    total = var_theta + var_h
    return (var_theta * mu_h + var_h * mu_theta) / total, var_h * var_theta / total


def gaussian_log_prob(x: torch.Tensor, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """log N(x; mu, var) per dimension."""
    diff = x - mu
    return -0.5 * (diff * diff / var + var.log() + LOG_2PI)


def policy_log_prob(heads: Heads, batch: dict[str, torch.Tensor], behaviour: bool) -> torch.Tensor:
    """log pi(a|s) per sample and action dimension (B, A): under pi_b = pi_theta * pi_h
    (eq. 22-24) when ``behaviour`` and the batch has a prior (the released code), else under
    pi_theta (eq. 19 as printed; A3C)."""
    mu, var = heads.mu, heads.var
    if behaviour and "prior_mu" in batch:
        mu, var = gaussian_product(mu, var, batch["prior_mu"], batch["prior_var"])
    return gaussian_log_prob(batch["actions"], mu, var)


def lwh_loss(
    heads: Heads,
    batch: dict[str, torch.Tensor],
    entropy_coef: torch.Tensor,
    value_coef: float,
    behaviour: bool = True,
    ppo_clip: float | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The released code's loss over one member's batch (LwH; A3C without a prior).

    ``policy = -sum(log pi_b(a|s) * A) - entropy_coef * sum(H(pi_theta))``,
    ``value = 0.5 * sum((R - V)^2)``, ``total = policy + value_coef * value``. With
    ``ppo_clip`` the policy term is PPO's clipped surrogate,
    ``-sum(min(r A, clip(r, 1 - eps, 1 + eps) A))``, r = pi / pi_old (the ratio in float64:
    a far-off one overflows float32's exp).

    Returns:
        The total, and ``loss/policy``, ``loss/value``, ``loss/entropy`` (the mean over
        samples of the entropy summed over action dimensions) and, for PPO,
        ``train/ppo_clip_fraction`` (the share of ratios outside 1 +- eps, as SB3 reports it).
    """
    logp = policy_log_prob(heads, batch, behaviour).sum(-1)  # (B,)
    adv = batch["advantages"]
    entropy = 0.5 * (heads.var.log() + LOG_2PI + 1.0)  # (B, A) of pi_theta
    info: dict[str, Any] = {}
    if ppo_clip is None:
        per_sample = -(logp * adv)
        policy = per_sample.sum()
        policy_metric = per_sample.detach().double().sum()
    else:
        ratio = torch.exp(logp.double() - batch["old_logp"])
        a64 = adv.double()
        surrogate = torch.minimum(ratio * a64, ratio.clamp(1 - ppo_clip, 1 + ppo_clip) * a64)
        policy = -surrogate.sum()
        policy_metric = policy.detach()
        info["train/ppo_clip_fraction"] = ((ratio.detach() - 1.0).abs() > ppo_clip).double().mean()
    policy = policy - entropy_coef * entropy.sum()
    err = heads.value - batch["returns"]
    value = 0.5 * (err * err).sum()
    entropy64 = entropy.detach().double()
    info["loss/policy"] = policy_metric - entropy_coef.detach().double() * entropy64.sum()
    info["loss/value"] = 0.5 * (err.detach().double() ** 2).sum()
    info["loss/entropy"] = entropy64.sum(-1).mean()
    return policy + value_coef * value.to(policy.dtype), info
