"""An independent torch autograd form of the LwH network and loss (the first build's), to
check the hand-written numpy backward pass against."""

from __future__ import annotations

import math

import numpy as np
import torch

from lwh.algos.actor_critic import ActorCritic

LOG_2PI = math.log(2.0 * math.pi)


def torch_params(net: ActorCritic, k: int = 0) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Leaf tensors (W as (in, out), b) with gradients, copied from member k of ``net``."""
    return [
        (torch.tensor(W[k], requires_grad=True), torch.tensor(b[k], requires_grad=True))
        for W, b in net.layers
    ]


def torch_forward(layers, obs: torch.Tensor):
    """value (B,), mean, variance (B, 2), as Fig. 2."""
    z = obs
    for W, b in layers[:-1]:
        z = torch.nn.functional.leaky_relu(z @ W + b, 0.1)
    W, b = layers[-1]
    out = z @ W + b
    s = torch.nn.functional.softsign(out[:, 1:])
    return out[:, 0], s[:, :2], 0.5 * (s[:, 2:] + 1.0) + 1e-5


def torch_loss(
    layers,
    obs,
    actions,
    prior_mu,
    prior_var,
    adv,
    returns,
    entropy_coef=0.01,
    value_coef=0.5,
    logprob="behaviour",
):
    """The released code's loss: sums over samples."""
    value, mu, var = torch_forward(layers, obs)
    if prior_mu is not None:
        total = var + prior_var
        mu_b, var_b = (var * prior_mu + prior_var * mu) / total, prior_var * var / total
    else:
        mu_b, var_b = mu, var
    m, v = (mu_b, var_b) if logprob == "behaviour" else (mu, var)
    logp = (-0.5 * ((actions - m) ** 2 / v + torch.log(v) + LOG_2PI)).sum(-1)
    ent = (0.5 * (torch.log(var) + LOG_2PI + 1.0)).sum(-1)
    policy = -(logp * adv).sum() - entropy_coef * ent.sum()
    return policy + value_coef * 0.5 * ((returns - value) ** 2).sum()


def flat_grad(layers) -> np.ndarray:
    """The gradients in ``ActorCritic.flat``'s order."""
    parts = []
    for W, b in layers:
        parts += [W.grad.numpy().ravel(), b.grad.numpy().ravel()]
    return np.concatenate(parts)
