"""LwH with a KL penalty between the policy and the prior: a new loss term, no gradient code.

The worked example of docs/extending.md. It subclasses the synchronous runner, wraps its
loss in one more term, and registers itself as ``algo=lwh_kl``; autograd differentiates the
new loss and the population machinery (populations, checkpoints, PBT, MLflow) is LwH's.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lwh.algos import lwh, lwh_config, register_algo
from lwh.algos.learner import LossFn
from lwh.algos.lwh import LwHConfig, LwHRunner


@dataclass
class KLConfig(LwHConfig):
    """LwH's settings, the autograd learner, and the penalty's weight."""

    name: str = "lwh_kl"
    learner: str = "autograd"
    kl_coef: float = 0.1


def gaussian_kl(mu: torch.Tensor, var: torch.Tensor, mu_h: torch.Tensor, var_h: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, var) || N(mu_h, var_h)) per dimension."""
    return 0.5 * (var / var_h + (mu - mu_h) ** 2 / var_h - 1.0 + torch.log(var_h / var))


class KLRunner(LwHRunner):
    """LwH's runner; its loss adds ``kl_coef * sum KL(pi_theta || pi_h)``."""

    def make_loss(self) -> LossFn:
        base, coef = super().make_loss(), self.cfg.kl_coef  # type: ignore[attr-defined]

        def loss(heads, batch, entropy_coef):
            total, info = base(heads, batch, entropy_coef)
            kl = gaussian_kl(heads.mu, heads.var, batch["prior_mu"], batch["prior_var"]).sum()
            info["loss/kl_prior"] = kl.detach().double()
            return total + coef * kl, info

        return loss


def check(cfg: KLConfig, ctx) -> None:
    """LwH's checks, and the penalty's."""
    lwh_config.check(cfg, ctx)
    if cfg.learner != "autograd":
        raise ValueError(f"algo=lwh_kl needs algo.learner=autograd, got {cfg.learner!r}")
    if not cfg.kl_coef >= 0:
        raise ValueError(f"algo.kl_coef={cfg.kl_coef!r} must be >= 0")


register_algo(
    "lwh_kl", KLConfig(), KLRunner, check, lwh.shareable, member_bytes=lwh.member_bytes, pbt=lwh.supports_pbt
)
