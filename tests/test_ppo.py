"""PPO as the on-policy learner's option (``algo.policy_loss=ppo``; SPEC section 5 offers it
to POfD): the clipped surrogate's gradient against torch autograd, PPO's first step equal to
the policy-gradient update, members alone and in a population alike, and bad settings refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from reference_lwh import LOG_2PI, flat_grad, torch_forward, torch_params
from train_helpers import random_batch

from lwh.algos import ALGOS
from lwh.algos.actor_critic import ActorCritic
from lwh.algos.adam import FlatAdam
from lwh.algos.handwritten import log_prob, lwh_loss_grad, ppo_update, update
from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.algos.lwh_config import check
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext


def _torch_ppo_loss(layers, b, old, clip, entropy_coef=0.01, value_coef=0.5):
    """PPO's loss, written plainly in torch (pi_theta: no prior)."""
    t = {
        k: torch.from_numpy(np.ascontiguousarray(getattr(b, k)[0]))
        for k in ("obs", "actions", "advantages", "returns")
    }
    value, mu, var = torch_forward(layers, t["obs"])
    logp = (-0.5 * ((t["actions"] - mu) ** 2 / var + torch.log(var) + LOG_2PI)).sum(-1)
    ratio = torch.exp(logp - torch.from_numpy(old[0]))
    adv = t["advantages"]
    surrogate = torch.minimum(ratio * adv, torch.clamp(ratio, 1 - clip, 1 + clip) * adv)
    ent = (0.5 * (torch.log(var) + LOG_2PI + 1.0)).sum(-1)
    return (
        -surrogate.sum() - entropy_coef * ent.sum() + value_coef * 0.5 * ((t["returns"] - value) ** 2).sum()
    )


def test_clipped_surrogate_gradient_equals_torch_autograd():
    rng = np.random.default_rng(11)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 40, with_prior=False)
    cfg = LwHConfig(policy_loss="ppo", ppo_clip=0.2)
    cache = net.forward_train(b.obs)
    # pi_old off the current policy so that ratios fall on both sides of the clip range.
    old = log_prob(cache.out, b, cfg) + rng.normal(0.0, 0.4, (1, 40)).astype(np.float32)
    d_out, info = lwh_loss_grad(cache.out, b._replace(old_logp=old), cfg)
    frac = info["train/ppo_clip_fraction"][0]
    assert 0.1 < frac < 0.9  # both branches are exercised
    grad = net.backward(cache, d_out, 1)[0, 0, : net.num_params]
    layers = torch_params(net)
    loss = _torch_ppo_loss(layers, b, old, 0.2)
    loss.backward()
    np.testing.assert_allclose(grad, flat_grad(layers), atol=1e-5, rtol=1e-5)
    assert info["loss/policy"][0] + 0.5 * info["loss/value"][0] == pytest.approx(loss.item(), rel=1e-5)


def test_at_pi_old_the_surrogate_gradient_is_the_policy_gradient():
    rng = np.random.default_rng(12)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 30, with_prior=True)
    cfg = LwHConfig(policy_loss="ppo")
    cache = net.forward_train(b.obs)
    at_old = b._replace(old_logp=log_prob(cache.out, b, cfg))
    d_ppo, info = lwh_loss_grad(cache.out, at_old, cfg)
    d_pg, _ = lwh_loss_grad(cache.out, b, LwHConfig())
    np.testing.assert_allclose(d_ppo, d_pg, rtol=1e-5, atol=1e-7)
    assert info["train/ppo_clip_fraction"][0] == 0.0


def test_one_epoch_one_minibatch_without_normalisation_is_the_policy_gradient_step():
    rng = np.random.default_rng(13)
    b = random_batch(rng, 64, with_prior=False, K=2)

    def fresh() -> tuple[ActorCritic, FlatAdam]:
        net = ActorCritic(22, rngs=[np.random.default_rng(1), np.random.default_rng(2)])
        return net, FlatAdam(net.flat, 1e-3, True, 0.0, size=net.num_params)

    start = fresh()[0].flat.copy()
    (a, opt_a), (c, opt_c) = fresh(), fresh()
    ppo = LwHConfig(policy_loss="ppo", ppo_epochs=1, ppo_normalize_advantages=False)
    ppo_update(a, opt_a, b, ppo, 1, [np.random.default_rng(s) for s in (5, 6)])
    update(c, opt_c, b, LwHConfig(t_max=64), 1)
    # The same samples summed in another order: Adam's first step (lr 1e-3 per weight) is
    # the same to float32 rounding, which Adam's normalisation magnifies only for weights
    # whose gradient is near its epsilon (a few in 243,584).
    step_a, step_c = a.flat - start, c.flat - start
    assert np.abs(step_c).max() == pytest.approx(1e-3, rel=1e-3)
    close = np.isclose(step_a, step_c, atol=1e-6, rtol=0)
    assert close.mean() > 0.9999
    np.testing.assert_allclose(step_a, step_c, atol=3e-5)


def test_epochs_and_minibatches_give_that_many_steps_and_the_clip_binds():
    rng = np.random.default_rng(14)
    b = random_batch(rng, 64, with_prior=False)
    net = ActorCritic(22, rng=np.random.default_rng(3))
    opt = FlatAdam(net.flat, 3e-3, True, 0.0, size=net.num_params)
    info = ppo_update(net, opt, b, LwHConfig(policy_loss="ppo", ppo_epochs=5), 4, [np.random.default_rng(0)])
    assert opt.state_dict(0)["step"] == 20
    assert info["train/ppo_clip_fraction"][0] > 0.0  # later passes moved the policy past the clip


def _ctxs(num_envs: int = 4) -> list[RunContext]:
    base = RunContext(make_params("paper"), "sparse", "none", 0.4, False, NaiveLegs(), 5e-5, num_envs, 0)
    return [dataclasses.replace(base, seed=s) for s in (0, 1, 2)]


def test_a_ppo_member_follows_its_run_alone():
    cfg = dataclasses.replace(ALGOS["a3c"].defaults, policy_loss="ppo", ppo_epochs=2, minibatches=2)
    ctxs = _ctxs()
    pop = LwHRunner(cfg, ctxs)
    pop_info = [pop.iterate() for _ in range(20)]
    assert "train/ppo_clip_fraction" in pop_info[-1][0]
    for k, ctx in enumerate(ctxs):
        alone = LwHRunner(cfg, [ctx])
        info = [alone.iterate()[0] for _ in range(20)]
        np.testing.assert_array_equal(pop.net.flat[k], alone.net.flat[0])
        got = [step[k]["loss/value"] for step in pop_info]
        np.testing.assert_allclose(got, [step["loss/value"] for step in info], rtol=1e-12)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"policy_loss": "trpo"}, r"algo.policy_loss='trpo' is not allowed; choose one of \['a2c', 'ppo'\]"),
        ({"ppo_clip": 0.0}, r"algo.ppo_clip=0.0 must lie in \(0, 1\)"),
        ({"ppo_epochs": 0}, r"algo.ppo_epochs=0 must be >= 1"),
    ],
)
def test_bad_ppo_settings_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        LwHConfig(**changes)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"runner": "async"}, "algo.policy_loss=ppo runs on the sync runner"),
        ({"update": "a3c"}, "drop algo.update=a3c"),
        ({"minibatches": 4, "t_max": 0}, None),
    ],
)
def test_ppo_refuses_what_it_cannot_run(changes, message):
    if message is None:  # t_max < 1 is refused by the config itself
        with pytest.raises(ValueError, match=r"algo\.t_max=0 must be >= 1"):
            LwHConfig(policy_loss="ppo", **changes)
        return
    cfg = dataclasses.replace(ALGOS["a3c"].defaults, policy_loss="ppo", **changes)
    with pytest.raises(ValueError, match=message):
        check(cfg, _ctxs()[0])


def test_a_far_off_ratio_gives_a_zero_not_a_nan_gradient():
    rng = np.random.default_rng(15)
    net = ActorCritic(22, rng=rng)
    b = random_batch(rng, 8, with_prior=False)
    b = b._replace(advantages=np.abs(b.advantages) + 0.1)  # A > 0: a huge ratio is clipped
    cfg = LwHConfig(policy_loss="ppo", entropy_coef=0.0, value_coef=0.0)
    cache = net.forward_train(b.obs)
    old = log_prob(cache.out, b, cfg) - 100.0  # pi / pi_old = e^100, beyond float32
    d_out, info = lwh_loss_grad(cache.out, b._replace(old_logp=old), cfg)
    assert np.isfinite(d_out).all() and not d_out.any()
    assert info["train/ppo_clip_fraction"][0] == 1.0


def test_ppo_minibatches_may_exceed_the_envs_but_not_the_samples():
    cfg = dataclasses.replace(ALGOS["a3c"].defaults, policy_loss="ppo", t_max=64, minibatches=32)
    check(cfg, _ctxs(16)[0])  # 32 minibatches of 32 from 16 x 64 samples
    with pytest.raises(ValueError, match=r"algo.minibatches=2000 exceeds the rollout's 1024 samples"):
        check(dataclasses.replace(cfg, minibatches=2000), _ctxs(16)[0])
    with pytest.raises(ValueError, match=r"must be <= train.num_envs \(16\)"):
        check(dataclasses.replace(cfg, policy_loss="a2c"), _ctxs(16)[0])
