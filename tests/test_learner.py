"""The learner's pieces against hand computations and torch autograd."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from reference_lwh import flat_grad, torch_forward, torch_loss, torch_params
from train_helpers import random_batch

from lwh.algos.actor_critic import ActorCritic
from lwh.algos.adam import FlatAdam
from lwh.algos.handwritten import lwh_loss_grad, ppo_update, update
from lwh.algos.lwh import Batch, LwHConfig, prior_variance_scale, segment_major
from lwh.algos.onpolicy import Rollout, gae, gaussian_product


def test_gae_by_hand_with_terminal_and_truncation():
    # One env, 3 steps; gamma 0.5, lambda 0.5.
    r = np.array([[1.0], [0.0], [2.0]])
    v = np.array([[0.5], [1.0], [1.5]])
    # Step 1 ends the episode by truncation (bootstrap 4.0 from its final observation).
    nv = np.array([[1.0], [4.0], [3.0]])
    end = np.array([[False], [True], [False]])
    adv = gae(r, v, nv, end, gamma=0.5, lam=0.5)
    d2 = 2.0 + 0.5 * 3.0 - 1.5  # 2.0
    d1 = 0.0 + 0.5 * 4.0 - 1.0  # 1.0, no carry across the episode end
    d0 = 1.0 + 0.5 * 1.0 - 0.5  # 1.0
    np.testing.assert_allclose(adv[:, 0], [d0 + 0.25 * d1, d1, d2])


def test_gae_lambda_one_gives_discounted_returns_minus_value():
    r = np.array([[0.0], [0.0], [1.0]])
    v = np.array([[0.2], [0.3], [0.4]])
    nv = np.array([[0.3], [0.4], [0.0]])  # a true terminal at the end: V = 0
    end = np.array([[False], [False], [True]])
    adv = gae(r, v, nv, end, gamma=0.99, lam=1.0)
    np.testing.assert_allclose(adv[:, 0] + v[:, 0], [0.99**2, 0.99, 1.0], rtol=1e-6)


def test_product_of_gaussians():
    mu, var = gaussian_product(np.array([0.0]), np.array([1.0]), np.array([1.0]), np.array([0.25]))
    # var_b = 0.25 * 1 / 1.25 = 0.2; mu_b = (1 * 1 + 0.25 * 0) / 1.25 = 0.8
    np.testing.assert_allclose(mu, [0.8])
    np.testing.assert_allclose(var, [0.2])


def test_prior_variance_decay_schedule():
    cfg = LwHConfig()
    # Worker clock: t = T / J = 16000 / 16 = 1000 -> 1 + 5e-5 * 999.
    assert prior_variance_scale(cfg, 5e-5, 16_000, 16) == pytest.approx(1 + 5e-5 * 999)
    glob = LwHConfig(decay_clock="global")
    assert prior_variance_scale(glob, 5e-5, 16_000, 16) == pytest.approx(1 + 5e-5 * 15_999)
    std = LwHConfig(decay_target="std")
    assert prior_variance_scale(std, 5e-5, 16_000, 16) == pytest.approx((1 + 5e-5 * 999) ** 2)
    assert prior_variance_scale(cfg, 0.0, 10**7, 16) == 1.0
    assert prior_variance_scale(cfg, 5e-5, 0, 16) == 1.0


def test_network_heads_ranges_size_and_torch_twin():
    net = ActorCritic(22, rng=np.random.default_rng(0))
    obs = np.random.default_rng(1).standard_normal((64, 22)).astype(np.float32) * 3
    heads = net.forward(obs[None])
    assert heads.value.shape == (1, 64) and heads.mu.shape == heads.var.shape == (1, 64, 2)
    value, mu, var = (x[0] for x in heads)
    assert np.abs(mu).max() < 1.0 and var.min() > 1e-5 and var.max() <= 1.0 + 1e-5
    with torch.no_grad():
        tv, tm, ts = torch_forward(torch_params(net), torch.from_numpy(obs))
    np.testing.assert_allclose(value, tv.numpy(), atol=1e-5)
    np.testing.assert_allclose(mu, tm.numpy(), atol=1e-6)
    np.testing.assert_allclose(var, ts.numpy(), atol=1e-6)
    assert (
        net.num_params == 22 * 256 + 256 + 256 * 256 + 256 + 256 * 128 + 128 + 128 * 128 + 128 + 128 * 5 + 5
    )
    # torch nn.Linear's initialisation: uniform within 1/sqrt(fan_in).
    W1 = net.layers[0][0][0]
    assert np.abs(W1).max() <= 1 / math.sqrt(22) and np.abs(W1).max() > 0.9 / math.sqrt(22)


def _torch_batch(b: Batch, rows: slice = slice(None), k: int = 0) -> dict:
    def t(x):
        return None if x is None else torch.from_numpy(np.ascontiguousarray(x[k][rows]))

    return {
        "obs": t(b.obs), "actions": t(b.actions), "prior_mu": t(b.prior_mu), "prior_var": t(b.prior_var),
        "adv": t(b.advantages), "returns": t(b.returns),
    }  # fmt: skip


def test_loss_matches_the_released_formula_sample_by_sample():
    rng = np.random.default_rng(3)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 6)
    cache = net.forward_train(b.obs)
    _, info = lwh_loss_grad(cache.out, b, LwHConfig())
    policy = value = 0.0
    for i in range(6):
        v, mu, var = (x[0, 0] for x in net.forward(b.obs[:, i : i + 1]))
        pm, pv = b.prior_mu[0, i], b.prior_var[0, i]
        mu_b, var_b = (var * pm + pv * mu) / (var + pv), var * pv / (var + pv)
        logp = np.sum(-0.5 * ((b.actions[0, i] - mu_b) ** 2 / var_b + np.log(var_b) + math.log(2 * math.pi)))
        ent = np.sum(0.5 * (np.log(var) + math.log(2 * math.pi) + 1))
        policy += -logp * b.advantages[0, i] - 0.01 * ent
        value += 0.5 * (b.returns[0, i] - v) ** 2
    assert info["loss/policy"].shape == (1,)
    assert info["loss/policy"][0] == pytest.approx(policy, rel=1e-5)
    assert info["loss/value"][0] == pytest.approx(value, rel=1e-5)


@pytest.mark.parametrize("logprob", ["behaviour", "learned"])
@pytest.mark.parametrize("with_prior", [True, False])
def test_gradient_equals_torch_autograd(logprob, with_prior):
    rng = np.random.default_rng(4)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 20, with_prior)
    cfg = LwHConfig(logprob=logprob)
    cache = net.forward_train(b.obs)
    d_out, _ = lwh_loss_grad(cache.out, b, cfg)
    grad = net.backward(cache, d_out, 1)[0, 0, : net.num_params]
    layers = torch_params(net)
    tb = _torch_batch(b)
    args = (tb["obs"], tb["actions"], tb["prior_mu"], tb["prior_var"], tb["adv"], tb["returns"])
    loss = torch_loss(layers, *args, logprob=logprob)
    loss.backward()
    ref = flat_grad(layers)
    np.testing.assert_allclose(grad, ref, atol=1e-5, rtol=1e-5)


def test_batched_per_segment_gradients_equal_each_segment_alone():
    rng = np.random.default_rng(5)
    net = ActorCritic(22, rng=rng)
    J, T = 4, 20
    b = random_batch(rng, J * T)
    cache = net.forward_train(b.obs)
    d_out, _ = lwh_loss_grad(cache.out, b, LwHConfig())
    grads = net.backward(cache, d_out, J)
    assert grads.shape == (J, 1, net.flat.shape[1]) and not grads[..., net.num_params :].any()
    for g in range(J):
        layers = torch_params(net)
        tb = _torch_batch(b, slice(g * T, (g + 1) * T))
        torch_loss(
            layers, tb["obs"], tb["actions"], tb["prior_mu"], tb["prior_var"], tb["adv"], tb["returns"]
        ).backward()
        np.testing.assert_allclose(grads[g, 0, : net.num_params], flat_grad(layers), atol=1e-5, rtol=1e-5)


def _torch_sequential(net: ActorCritic, b: Batch, T: int, lr: float) -> np.ndarray:
    """The first build's update: torch autograd, torch Adam (amsgrad), one step per segment."""
    layers = torch_params(net)
    opt = torch.optim.Adam([p for pair in layers for p in pair], lr=lr, amsgrad=True)
    for g in range(b.obs.shape[1] // T):
        tb = _torch_batch(b, slice(g * T, (g + 1) * T))
        opt.zero_grad()
        torch_loss(
            layers, tb["obs"], tb["actions"], tb["prior_mu"], tb["prior_var"], tb["adv"], tb["returns"]
        ).backward()
        opt.step()
    return np.concatenate([x.detach().numpy().ravel() for pair in layers for x in pair])


def test_sequential_update_equals_torch_autograd_and_adam():
    rng = np.random.default_rng(6)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 3 * 20)
    expected = _torch_sequential(net, b, 20, lr=1e-3)
    cfg = LwHConfig(lr=1e-3)
    update(net, FlatAdam(net.flat, cfg.lr), b, cfg, groups=3)
    np.testing.assert_allclose(net.params[0], expected, atol=1e-5)


class _RecordingAdam(FlatAdam):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen: list[np.ndarray] = []

    def step(self, grad):
        self.seen.append(grad.copy())
        super().step(grad)


def test_a3c_update_applies_gradients_taken_at_the_collecting_weights():
    rng = np.random.default_rng(7)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 2 * 20)
    cfg = LwHConfig(update="a3c", lr=1e-3)
    # Reference: each segment's gradient alone, at the start weights.
    expected = []
    for g in range(2):
        layers = torch_params(net)
        tb = _torch_batch(b, slice(g * 20, (g + 1) * 20))
        torch_loss(
            layers, tb["obs"], tb["actions"], tb["prior_mu"], tb["prior_var"], tb["adv"], tb["returns"]
        ).backward()
        expected.append(flat_grad(layers))
    start = net.flat.copy()
    opt = _RecordingAdam(net.flat, cfg.lr)
    update(net, opt, b, cfg, groups=2)
    assert len(opt.seen) == 2 and opt.steps == 2
    for got, ref in zip(opt.seen, expected, strict=True):
        np.testing.assert_allclose(got[0, : net.num_params], ref, atol=1e-5, rtol=1e-5)
    assert not np.array_equal(net.flat, start)
    # The sequential update takes the second gradient after the first step instead.
    seq = ActorCritic(22, flat=start.copy())
    seq_opt = _RecordingAdam(seq.flat, cfg.lr)
    update(seq, seq_opt, b, LwHConfig(lr=1e-3), groups=2)
    np.testing.assert_allclose(seq_opt.seen[0], opt.seen[0], atol=1e-6)
    assert np.abs(seq_opt.seen[1] - opt.seen[1]).max() > 1e-4


def test_with_one_segment_the_two_updates_are_identical():
    rng = np.random.default_rng(8)
    b = random_batch(rng, 20)
    nets = [ActorCritic(22, rng=np.random.default_rng(9)) for _ in range(2)]
    for net, kind in zip(nets, ("sequential", "a3c"), strict=True):
        cfg = LwHConfig(update=kind)
        update(net, FlatAdam(net.flat, cfg.lr), b, cfg, groups=1)
    np.testing.assert_array_equal(nets[0].flat, nets[1].flat)


def test_flat_adam_equals_torch_adam_and_clips():
    rng = np.random.default_rng(10)
    flat = np.zeros(50, dtype=np.float32)
    adam = FlatAdam(flat, 1e-2, amsgrad=True, max_grad_norm=1.0)
    p = torch.zeros(50, requires_grad=True)
    opt = torch.optim.Adam([p], lr=1e-2, amsgrad=True)
    for _ in range(5):
        g = rng.standard_normal(50).astype(np.float32) * 3
        p.grad = torch.from_numpy(g.copy())
        torch.nn.utils.clip_grad_norm_([p], 1.0)
        opt.step()
        adam.step(g)
    np.testing.assert_allclose(flat, p.detach().numpy(), atol=1e-7)
    assert adam.steps == 5


def test_config_switch_errors():
    with pytest.raises(ValueError, match=r"decay_target='sigma'.*\['std', 'variance'\]"):
        LwHConfig(decay_target="sigma")
    with pytest.raises(ValueError, match=r"algo.update='batched'.*\['a3c', 'sequential'\]"):
        LwHConfig(update="batched")
    with pytest.raises(ValueError, match=r"algo\.lr=0\.0 must be > 0"):
        LwHConfig(lr=0.0)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"algo\.reward_scale=.* must be a finite number > 0"):
            LwHConfig(reward_scale=bad)


def test_reward_scale_scales_the_advantages_and_value_targets_only():
    rng = np.random.default_rng(3)
    T, K, J, D, A = 4, 1, 2, 3, 2
    end = np.zeros((T, K, J), dtype=bool)
    end[1, 0, 0] = True
    values = rng.normal(size=(T, K, J)).astype(np.float32)
    next_values = rng.normal(size=(T, K, J)).astype(np.float32)
    next_values[1, 0, 0] = 0.0  # V = 0 after a true terminal, as the collector sets it
    rollout = Rollout(
        rng.normal(size=(T, K, J, D)).astype(np.float32), rng.normal(size=(T, K, J, A)).astype(np.float32),
        None, None, np.array([[[1.0, -2.0]], [[0.5, 3.0]], [[0.0, 1.0]], [[-1.0, 2.0]]], dtype=np.float32),
        values, next_values, end,
    )  # fmt: skip
    plain = segment_major(rollout, LwHConfig())
    scaled = segment_major(rollout, LwHConfig(reward_scale=0.25))
    by_hand = segment_major(rollout._replace(rewards=rollout.rewards * 0.25), LwHConfig())
    np.testing.assert_array_equal(scaled.advantages, by_hand.advantages)
    np.testing.assert_array_equal(scaled.returns, by_hand.returns)
    assert not np.allclose(scaled.advantages, plain.advantages)
    np.testing.assert_array_equal(scaled.obs, plain.obs)
    np.testing.assert_array_equal(scaled.actions, plain.actions)
    # Value targets are scaled rewards plus the (unscaled) collecting values' bootstraps:
    # env 0's episode ends at step 1 (terminal), so its step-1 target is the scaled reward.
    assert scaled.returns[0, 1] == np.float32(0.5 * 0.25)


@pytest.mark.parametrize("clip", [0.0, 5.0])
@pytest.mark.parametrize("kind", ["sequential", "a3c"])
def test_a_population_update_is_each_members_update_alone(kind, clip):
    """K members in one stacked network and one fused Adam step as K networks alone, with
    each member's gradient clipped by its own norm."""
    rng = np.random.default_rng(11)
    K, J, T = 3, 4, 20
    b = random_batch(rng, J * T, K=K)
    cfg = LwHConfig(update=kind, lr=1e-3, max_grad_norm=clip)
    pop = ActorCritic(22, rngs=[np.random.default_rng(100 + k) for k in range(K)])
    opt = FlatAdam(pop.flat, cfg.lr, max_grad_norm=cfg.max_grad_norm, size=pop.num_params)
    for _ in range(2):
        info = update(pop, opt, b, cfg, groups=J)
    assert info["loss/policy"].shape == (K,)
    for k in range(K):
        alone = ActorCritic(22, rng=np.random.default_rng(100 + k))
        alone_opt = FlatAdam(alone.flat, cfg.lr, max_grad_norm=cfg.max_grad_norm, size=alone.num_params)
        part = Batch(*(None if x is None else x[k : k + 1] for x in b))
        for _ in range(2):
            alone_info = update(alone, alone_opt, part, cfg, groups=J)
        np.testing.assert_array_equal(pop.flat[k], alone.flat[0])
        assert info["loss/value"][k] == alone_info["loss/value"][0]
        assert opt.state_dict(k)["exp_avg"].shape == (pop.num_params,)
        np.testing.assert_array_equal(opt.state_dict(k)["exp_avg"], alone_opt.state_dict()["exp_avg"])
    # Member views see the population's weights.
    np.testing.assert_array_equal(pop.member(1).flat, pop.flat[1:2])


@pytest.mark.parametrize("kind", ["sequential", "a3c", "ppo"])
def test_members_with_their_own_lr_and_entropy_coef_update_as_alone(kind):
    """Per-member learning rates (FlatAdam.set_lr) and entropy coefficients, as PBT sets
    them: each member's weights, moments and losses equal its run alone with its values, bit
    for bit; the shared step count advances once a step."""
    rng = np.random.default_rng(12)
    K, J, T = 3, 4, 20
    b = random_batch(rng, J * T, K=K)
    lrs, coefs = [1e-3, 1.25e-3, 8e-4], np.array([0.01, 0.0125, 0.0])
    update_kind = "sequential" if kind == "ppo" else kind
    cfg = LwHConfig(
        update=update_kind, lr=1e-3, max_grad_norm=5.0, policy_loss="ppo" if kind == "ppo" else "a2c"
    )

    def step(net, opt, batch, c, ks):
        if kind == "ppo":
            return ppo_update(net, opt, batch, c, J, [np.random.default_rng(50 + k) for k in ks], coef_of(ks))
        return update(net, opt, batch, c, J, coef_of(ks))

    def coef_of(ks):
        return coefs[ks] if len(ks) > 1 else float(coefs[ks[0]])

    pop = ActorCritic(22, rngs=[np.random.default_rng(100 + k) for k in range(K)])
    opt = FlatAdam(pop.flat, cfg.lr, max_grad_norm=cfg.max_grad_norm, size=pop.num_params)
    for k, lr in enumerate(lrs):
        opt.set_lr(k, lr)
    for _ in range(2):
        info = step(pop, opt, b, cfg, list(range(K)))
    assert opt.steps == 2 * (J * cfg.ppo_epochs if kind == "ppo" else J)
    for k in range(K):
        alone_cfg = dataclasses.replace(cfg, lr=lrs[k], entropy_coef=float(coefs[k]))
        alone = ActorCritic(22, rng=np.random.default_rng(100 + k))
        alone_opt = FlatAdam(alone.flat, alone_cfg.lr, max_grad_norm=cfg.max_grad_norm, size=alone.num_params)
        part = Batch(*(None if x is None else x[k : k + 1] for x in b))
        for _ in range(2):
            if kind == "ppo":
                alone_info = ppo_update(alone, alone_opt, part, alone_cfg, J, [np.random.default_rng(50 + k)])
            else:
                alone_info = update(alone, alone_opt, part, alone_cfg, J)
        np.testing.assert_array_equal(pop.flat[k], alone.flat[0])
        np.testing.assert_array_equal(opt.state_dict(k)["exp_avg_sq"], alone_opt.state_dict()["exp_avg_sq"])
        assert info["loss/policy"][k] == alone_info["loss/policy"][0]
        assert info["loss/entropy"][k] == alone_info["loss/entropy"][0]
        assert opt.state_dict(k)["step"] == alone_opt.state_dict()["step"]
    assert not np.array_equal(pop.flat[0], pop.flat[1])
    with pytest.raises(ValueError, match=r"members have different learning rates"):
        _ = opt.lr
    with pytest.raises(ValueError, match=r"lr=0\.0 must be > 0"):
        opt.set_lr(0, 0.0)
