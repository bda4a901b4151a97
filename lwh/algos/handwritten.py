"""The hand-derived on-policy learner's loss gradient and updates (``algo.learner=handwritten``):
the gradient of LwH's loss with respect to the network's heads, derived by hand
(:func:`lwh_loss_grad`: the product with the prior, eq. 22-24, the policy gradient or PPO's
clipped surrogate, the entropy bonus and the value loss), back-propagated by
``lwh.algos.actor_critic``'s hand-written backward pass, and A3C's two update schedules and
PPO's epochs on top (:func:`update`, :func:`ppo_update`).

The autograd learner (``lwh.algos.learner``, ``lwh.algos.losses``) computes the same
mathematics from the loss alone (``tests/test_learner_fixture.py`` holds it to what this
module computed).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from lwh.algos.actor_critic import ActorCritic, ForwardCache, heads_backward, split_heads
from lwh.algos.adam import FlatAdam
from lwh.algos.lwh_config import LwHConfig
from lwh.algos.onpolicy import gaussian_product
from lwh.engine import device_of, namespace, to_numpy
from lwh.engine.ops import contiguous, mean64, sum64

if TYPE_CHECKING:
    from lwh.algos.lwh import Batch

LOG_2PI = math.log(2.0 * math.pi)


def _log_prob(
    mu: np.ndarray, var: np.ndarray, batch: Batch, cfg: LwHConfig
) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray]:
    """The policy-gradient's distribution (pi_b with ``logprob=behaviour`` and a prior, else
    pi_theta) and its log density per action dimension: (use_b, its variance, a - its mean,
    log p), (K, B, A) each."""
    if batch.prior_mu is not None and batch.prior_var is not None:
        mu_b, var_b = gaussian_product(mu, var, batch.prior_mu, batch.prior_var)
    else:
        mu_b, var_b = mu, var
    use_b = cfg.logprob == "behaviour" and batch.prior_mu is not None
    m, v = (mu_b, var_b) if use_b else (mu, var)
    diff = batch.actions - m
    return use_b, v, diff, -0.5 * (diff * diff / v + namespace(v).log(v) + LOG_2PI)


def log_prob(out: np.ndarray, batch: Batch, cfg: LwHConfig) -> np.ndarray:
    """log pi(a|s) of the batch's actions under the network output ``out``, (K, B): the
    density the policy gradient uses (PPO's pi_old when ``out`` is the collecting
    parameters')."""
    _, mu, var = split_heads(out)
    return sum64(_log_prob(mu, var, batch, cfg)[3], -1)


def _entropy_coefs(cfg: LwHConfig, coefs: float | np.ndarray | None, out: Any) -> tuple[Any, Any]:
    """The entropy coefficient as the loss (float64) and the gradient (``out``'s float32)
    use it: Python floats while the members share one, else (K,) and (K, 1, 1) arrays
    (a float32 coefficient halved is the float32 of the float's half, so a member's
    gradient is the one its run alone computes)."""
    if coefs is None:
        return cfg.entropy_coef, cfg.entropy_coef
    if isinstance(coefs, float | int):
        return float(coefs), float(coefs)
    coefs = np.asarray(coefs, dtype=np.float64)
    if np.all(coefs == coefs[0]):
        return float(coefs[0]), float(coefs[0])
    grad = coefs.astype(np.float32).reshape(-1, 1, 1)
    xp = namespace(out)
    if xp is np:
        return coefs, grad
    return xp.asarray(coefs, device=device_of(out)), xp.asarray(grad, device=device_of(out))


def lwh_loss_grad(
    out: np.ndarray, batch: Batch, cfg: LwHConfig, entropy_coef: float | np.ndarray | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The released code's loss over each member's batch and its gradient with respect to
    the network's output (sums over samples, no means).

    ``policy = -sum(log pi_b(a|s) * A) - entropy_coef * sum(H(pi_theta))``,
    ``value = 0.5 * sum((R - V)^2)``, ``total = policy + value_coef * value``;
    pi_b = pi_theta * pi_h normalised (eq. 22-24), pi_b = pi_theta without a prior.
    With ``batch.old_logp`` (``policy_loss=ppo``) the policy term is PPO's clipped
    surrogate, ``-sum(min(r A, clip(r, 1 - eps, 1 + eps) A))``, r = pi / pi_old: its
    gradient is the policy gradient's with A replaced by ``r A`` where the unclipped term
    is the smaller, 0 elsewhere.

    ``entropy_coef``: each member's coefficient, (K,) float64 (population-based training's);
    None: ``cfg.entropy_coef`` for all. Member k's arithmetic is that of its run alone.

    Returns:
        d total / d out, (K, B, 1 + 2A); and the ``loss/...`` metrics, (K,) each.
    """
    xp = namespace(out)
    coef, grad_coef = _entropy_coefs(cfg, entropy_coef, out)
    value, mu, var = split_heads(out)
    adv = batch.advantages[..., None]
    use_b, v, diff, logp = _log_prob(mu, var, batch, cfg)
    mu_h, var_h = batch.prior_mu, batch.prior_var
    entropy = 0.5 * (xp.log(var) + LOG_2PI + 1.0)  # (K, B, A) of pi_theta
    err = value - batch.returns
    info: dict[str, np.ndarray] = {}
    if batch.old_logp is None:
        policy_loss = -sum64(xp.sum(logp, axis=-1) * batch.advantages, -1)
    else:
        # float64: a far-off ratio overflows float32's exp (and inf * 0 would be NaN).
        ratio = np.exp(logp.sum(-1, dtype=np.float64) - batch.old_logp)  # (K, B)
        eps = cfg.ppo_clip
        a64 = batch.advantages.astype(np.float64)
        surrogate = np.minimum(ratio * a64, np.clip(ratio, 1 - eps, 1 + eps) * a64)
        policy_loss = -surrogate.sum(-1)
        unclipped = np.where(a64 >= 0, ratio <= 1 + eps, ratio >= 1 - eps)
        adv = np.where(unclipped, a64 * ratio, 0.0).astype(logp.dtype)[..., None]
        # As SB3 reports it: the share of samples whose ratio lies outside 1 +- eps.
        info["train/ppo_clip_fraction"] = (np.abs(ratio - 1.0) > eps).mean(-1)
    policy_loss -= coef * sum64(entropy, (-2, -1))
    value_loss = 0.5 * sum64(err * err, -1)

    # Gradients: d logp / d m = diff / v; d logp / d v = 0.5 (diff^2 / v^2 - 1 / v).
    d_m = -adv * diff / v
    d_v = -adv * 0.5 * (diff * diff / (v * v) - 1.0 / v)
    if use_b:
        # Through the product: d mu_b/d mu = var_h/tot, d mu_b/d var = var_h (mu_h - mu)/tot^2,
        # d var_b/d var = (var_h/tot)^2.
        ratio = var_h / (var + var_h)
        d_mu = d_m * ratio
        d_var = d_m * ratio * (mu_h - mu) / (var + var_h) + d_v * ratio * ratio
    else:
        d_mu, d_var = d_m, d_v
    if isinstance(grad_coef, float) or xp is np:
        d_var = d_var - grad_coef * 0.5 / var
    else:  # as torch computes ``float / tensor``: ``tensor.reciprocal() * float``
        d_var = d_var - var.reciprocal() * (grad_coef * 0.5)
    d_out = heads_backward(out, cfg.value_coef * err, d_mu, d_var)
    info |= {
        "loss/policy": policy_loss,
        "loss/value": value_loss,
        "loss/entropy": mean64(xp.sum(entropy, axis=-1), -1),
    }
    return d_out, info


# -------------------------------------------------------------------------- update
def update(
    net: ActorCritic,
    opt: FlatAdam,
    batch: Batch,
    cfg: LwHConfig,
    groups: int,
    entropy_coef: float | np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """A3C's optimizer-step count: ``groups`` Adam steps on each member's batch of
    ``groups`` blocks of worker segments (``groups = J``: one step per 20-sample segment).
    Each step is one fused Adam call over all members.

    ``sequential``: block g's gradient at the parameters step g - 1 left.
    ``a3c``: every block's gradient at the collecting parameters (one batched pass,
    per-block weight gradients as batched matrix products), applied one after another.
    With one block the two are the same computation. ``entropy_coef``: each member's, as
    :func:`lwh_loss_grad` takes it.

    Returns:
        The ``loss/...`` metrics, (K,) each: per-step sums, averaged over the steps.
    """
    n = batch.obs.shape[1]
    if cfg.update == "a3c":
        cache: ForwardCache = net.forward_train(batch.obs)
        d_out, info = lwh_loss_grad(cache.out, batch, cfg, entropy_coef)
        for grad in net.backward(cache, d_out, groups):
            opt.step(grad)
        # Per-step sums, as the sequential update reports them.
        return {k: to_numpy(v if k == "loss/entropy" else v / groups) for k, v in info.items()}
    segments = n // cfg.t_max
    infos: list[dict[str, np.ndarray]] = []
    for lo, hi in itertools.pairwise(np.linspace(0, segments, groups + 1).astype(int) * cfg.t_max):
        # Contiguous copies: each member's block then takes the BLAS path it takes alone,
        # so a member's arithmetic does not depend on the population around it.
        part = type(batch)(*(None if x is None else contiguous(x[:, lo:hi]) for x in batch))
        cache = net.forward_train(part.obs)
        d_out, info = lwh_loss_grad(cache.out, part, cfg, entropy_coef)
        opt.step(net.backward(cache, d_out, 1)[0])
        infos.append(info)
    return _mean_over_steps(infos)


def _sum_in_order(rows: list[np.ndarray]) -> np.ndarray:
    """The elementwise sum of ``rows``, added one after another."""
    total = np.array(rows[0])  # a copy, in its dtype
    for row in rows[1:]:
        total += row
    return total


def _mean_over_steps(infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Each metric's mean over the optimizer steps, (K,) host arrays. On numpy the steps
    are summed one after another, so a member's means are its run alone's to the bit
    (``np.mean`` over axis 0 sums (n, 1) pairwise but (n, K) in order)."""
    if namespace(infos[0]["loss/value"]) is np:
        return {k: _sum_in_order([i[k] for i in infos]) / len(infos) for k in infos[0]}
    xp = namespace(infos[0]["loss/value"])
    return {k: to_numpy(xp.mean(xp.stack([i[k] for i in infos]), axis=0)) for k in infos[0]}


def ppo_update(
    net: ActorCritic,
    opt: FlatAdam,
    batch: Batch,
    cfg: LwHConfig,
    groups: int,
    rngs: list[np.random.Generator],
    entropy_coef: float | np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """PPO (``policy_loss=ppo``): ``ppo_epochs`` passes over each member's rollout, each a
    fresh permutation (member k's from ``rngs[k]``) cut into ``groups`` minibatches, one
    Adam step each; pi_old is the collecting parameters' policy. Value loss and entropy
    bonus as in :func:`lwh_loss_grad`.

    Returns:
        The ``loss/...`` and ``train/ppo_clip_fraction`` metrics, (K,) each, averaged over
        the steps.
    """
    old = log_prob(net.forward_train(batch.obs).out, batch, cfg)
    n = batch.obs.shape[1]
    bounds = np.linspace(0, n, groups + 1).astype(int)
    infos: list[dict[str, np.ndarray]] = []
    full = batch._replace(old_logp=old)
    for _ in range(cfg.ppo_epochs):
        order = np.stack([rng.permutation(n) for rng in rngs])  # (K, n)
        for lo, hi in itertools.pairwise(bounds):
            idx = order[:, lo:hi]
            part = type(full)(*(None if x is None else _take(x, idx) for x in full))
            if cfg.ppo_normalize_advantages:
                adv = part.advantages.astype(np.float64)
                std = adv.std(-1, keepdims=True) if adv.shape[1] > 1 else np.ones_like(adv[:, :1])
                adv = (adv - adv.mean(-1, keepdims=True)) / (std + 1e-8)
                part = part._replace(advantages=adv.astype(part.advantages.dtype))
            cache = net.forward_train(part.obs)
            d_out, info = lwh_loss_grad(cache.out, part, cfg, entropy_coef)
            opt.step(net.backward(cache, d_out, 1)[0])
            infos.append(info)
    return _mean_over_steps(infos)


def _take(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Each member's rows ``idx[k]`` of ``x`` (K, n, ...), a contiguous (K, m, ...) copy."""
    return np.ascontiguousarray(np.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1))
