"""The learner's pieces against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lwh.algos.common import gae, gaussian_entropy, gaussian_log_prob, gaussian_product
from lwh.algos.lwh import (
    ActorCritic,
    LwHConfig,
    Segment,
    lwh_loss,
    numpy_forward,
    numpy_weights,
    prior_variance_scale,
    segment_targets,
)


def test_gae_by_hand_with_terminal_and_truncation():
    # One env, 3 steps; gamma 0.5, lambda 0.5.
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    # Step 1 ends the episode by truncation (bootstrap 4.0 from its final observation).
    nv = torch.tensor([[1.0], [4.0], [3.0]])
    end = torch.tensor([[False], [True], [False]])
    adv = gae(r, v, nv, end, gamma=0.5, lam=0.5)
    d2 = 2.0 + 0.5 * 3.0 - 1.5  # 2.0
    d1 = 0.0 + 0.5 * 4.0 - 1.0  # 1.0, no carry across the episode end
    d0 = 1.0 + 0.5 * 1.0 - 0.5  # 1.0
    expected = [d0 + 0.25 * d1, d1, d2]
    torch.testing.assert_close(adv[:, 0], torch.tensor(expected))


def test_gae_lambda_one_gives_discounted_returns_minus_value():
    r = torch.tensor([[0.0], [0.0], [1.0]])
    v = torch.tensor([[0.2], [0.3], [0.4]])
    nv = torch.tensor([[0.3], [0.4], [0.0]])  # a true terminal at the end: V = 0
    end = torch.tensor([[False], [False], [True]])
    adv = gae(r, v, nv, end, gamma=0.99, lam=1.0)
    torch.testing.assert_close(adv[:, 0] + v[:, 0], torch.tensor([0.99**2, 0.99, 1.0]))


def test_product_of_gaussians():
    mu, var = gaussian_product(
        torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([1.0]), torch.tensor([0.25])
    )
    # var_b = 0.25 * 1 / 1.25 = 0.2; mu_b = (1 * 1 + 0.25 * 0) / 1.25 = 0.8
    torch.testing.assert_close(mu, torch.tensor([0.8]))
    torch.testing.assert_close(var, torch.tensor([0.2]))


def test_gaussian_log_prob_and_entropy():
    x, mu, var = torch.tensor([[0.5, -1.0]]), torch.tensor([[0.0, 0.0]]), torch.tensor([[0.25, 4.0]])
    expected = sum(
        -0.5 * ((a - 0.0) ** 2 / s + math.log(s) + math.log(2 * math.pi))
        for a, s in ((0.5, 0.25), (-1.0, 4.0))
    )
    assert float(gaussian_log_prob(x, mu, var)) == pytest.approx(expected, abs=1e-6)
    ent = sum(0.5 * (math.log(s) + math.log(2 * math.pi) + 1) for s in (0.25, 4.0))
    assert float(gaussian_entropy(var)) == pytest.approx(ent, abs=1e-6)


def test_prior_variance_decay_schedule():
    cfg = LwHConfig(beta=5e-5)
    # Worker clock: t = T / J = 16000 / 16 = 1000 -> 1 + 5e-5 * 999.
    assert prior_variance_scale(cfg, 16_000, 16) == pytest.approx(1 + 5e-5 * 999)
    glob = LwHConfig(beta=5e-5, decay_clock="global")
    assert prior_variance_scale(glob, 16_000, 16) == pytest.approx(1 + 5e-5 * 15_999)
    std = LwHConfig(beta=5e-5, decay_target="std")
    assert prior_variance_scale(std, 16_000, 16) == pytest.approx((1 + 5e-5 * 999) ** 2)
    assert prior_variance_scale(LwHConfig(beta=0.0), 10**7, 16) == 1.0
    assert prior_variance_scale(cfg, 0, 16) == 1.0


def test_network_heads_ranges_and_numpy_twin():
    torch.manual_seed(0)
    model = ActorCritic(22)
    obs = torch.randn(64, 22) * 3
    value, mu, var = model(obs)
    assert value.shape == (64,) and mu.shape == var.shape == (64, 2)
    assert mu.abs().max() < 1.0 and var.min() > 1e-5 and var.max() <= 1.0 + 1e-5
    v2, m2, s2 = numpy_forward(numpy_weights(model), obs.numpy())
    np.testing.assert_allclose(v2, value.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(m2, mu.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(s2, var.detach().numpy(), atol=1e-5)
    n_params = sum(p.numel() for p in model.parameters())
    assert n_params == 22 * 256 + 256 + 256 * 256 + 256 + 256 * 128 + 128 + 128 * 128 + 128 + 128 * 5 + 5


def test_loss_matches_the_released_formula():
    torch.manual_seed(1)
    model = ActorCritic(22)
    T, N = 3, 2
    obs = torch.randn(T, N, 22)
    actions = torch.randn(T, N, 2)
    pmu, pvar = torch.rand(T, N, 2) - 0.5, torch.full((T, N, 2), 0.16)
    rewards = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    values = torch.randn(T, N)
    nxt = torch.randn(T, N)
    end = torch.tensor([[False, False], [False, True], [False, False]])
    cfg = LwHConfig()
    adv, ret = segment_targets(rewards, values, nxt, end, cfg)
    loss, info = lwh_loss(model, Segment(obs, actions, pmu, pvar, adv, ret), cfg)
    # By hand, sample by sample.
    total = 0.0
    for t in range(T):
        for i in range(N):
            v, mu, var = (x[0] for x in model(obs[t, i : i + 1]))
            mu_b = (var * pmu[t, i] + pvar[t, i] * mu) / (var + pvar[t, i])
            var_b = var * pvar[t, i] / (var + pvar[t, i])
            logp = (
                -0.5 * ((actions[t, i] - mu_b) ** 2 / var_b + torch.log(var_b) + math.log(2 * math.pi))
            ).sum()
            ent = (0.5 * (torch.log(var) + math.log(2 * math.pi) + 1)).sum()
            total = total - logp * adv[t, i] - 0.01 * ent + 0.5 * 0.5 * (ret[t, i] - v) ** 2
    assert float(loss) == pytest.approx(float(total), rel=1e-5)
    assert set(info) == {"loss/policy", "loss/value", "loss/entropy"}


def test_a3c_loss_uses_the_learned_policy_only():
    torch.manual_seed(2)
    model = ActorCritic(22)
    obs, actions = torch.randn(2, 1, 22), torch.randn(2, 1, 2)
    adv, ret = torch.ones(2, 1), torch.zeros(2, 1)
    cfg = LwHConfig(use_prior=False)
    loss, _ = lwh_loss(model, Segment(obs, actions, None, None, adv, ret), cfg)
    v, mu, var = model(obs.reshape(2, 22))
    logp = gaussian_log_prob(actions.reshape(2, 2), mu, var)
    expected = -logp.sum() - 0.01 * gaussian_entropy(var).sum() + 0.25 * (v**2).sum()
    assert float(loss) == pytest.approx(float(expected), rel=1e-5)


def test_config_switch_errors():
    with pytest.raises(ValueError, match=r"decay_target='sigma'.*\['variance', 'std'\]"):
        LwHConfig(decay_target="sigma")
    with pytest.raises(ValueError, match="sigma_h and beta"):
        LwHConfig(beta=-1.0)
