"""The torch engine's learner (network, loss, backward, Adam, collection, runner) against the
numpy one, its populations and its determinism; and ``engine=`` as a run setting.

How the two engines compare: every stage of an update, given the same inputs, agrees within
about 1e-6 relative (the matrix products sum in another order: float32 rounding). A whole update
from the same state agrees less closely wherever the loss itself is ill-conditioned in
float32 (value residuals and action deviations near zero turn ulp-level differences of the
forward pass into relative ones), and training runs diverge chaotically afterwards exactly
as a numpy run does from a 1e-7 perturbation of its own weights (docs/simulator.md,
"Engines"). Runs are therefore compared within an engine: a member with its run alone, a
seed with itself, a resumed run with the uninterrupted one, all bit for bit.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import torch
from train_helpers import TINY, make_cfg

from lwh.algos.actor_critic import ActorCritic, ForwardCache
from lwh.algos.adam import FlatAdam
from lwh.algos.handwritten import lwh_loss_grad, update
from lwh.algos.lwh import LwHConfig, LwHRunner, segment_major
from lwh.engine import Engine, to_numpy
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext

TORCH = Engine("torch", "cpu")


NUMPY = Engine()


def _ctx(engine: Engine = NUMPY, **kw) -> RunContext:
    base = RunContext(
        make_params("paper"), "sparse", "naive", 0.4, False, NaiveLegs(), 5e-5, 8, 0, engine=engine
    )
    return dataclasses.replace(base, **kw)


def _on_torch(batch):
    return type(batch)(*(None if x is None else TORCH.asarray(x) for x in batch))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(a).max())


@pytest.mark.parametrize("upd", ["sequential", "a3c"])
def test_each_stage_of_100_updates_equals_numpy_within_1e_5(upd):
    """100 rollouts of a numpy population of 2 learning; at each, every stage of the torch
    learner from the numpy learner's state and inputs: the forward pass, the loss and its
    gradient, the backward pass, and the Adam step."""
    cfg = LwHConfig(update=upd, max_grad_norm=0.5 if upd == "sequential" else 0.0)
    r = LwHRunner(cfg, [_ctx(num_envs=4), _ctx(num_envs=4, seed=1, sigma_h=0.3)])
    net_t = ActorCritic(r.net.obs_dim, r.net.act_dim, flat=TORCH.asarray(r.net.flat.copy()))
    opt_t = FlatAdam(net_t.flat, cfg.lr, cfg.amsgrad, cfg.max_grad_norm, size=net_t.num_params)
    worst = dict.fromkeys(("forward", "d_out", "losses", "backward", "whole update losses"), 0.0)
    for _ in range(100):
        batch = segment_major(r.collector.collect(r.net, cfg.t_max), cfg)
        r.steps += cfg.t_max * r.num_envs
        bt = _on_torch(batch)
        net_t.flat.copy_(torch.from_numpy(r.net.flat))
        for key, value in r.opt.state.items():
            opt_t.state[key].copy_(value)
        cache_n, cache_t = r.net.forward_train(batch.obs), net_t.forward_train(bt.obs)
        worst["forward"] = max(worst["forward"], _rel(cache_n.out, to_numpy(cache_t.out)))
        # The loss and its gradient on the same network output.
        d_n, info_n = lwh_loss_grad(cache_n.out, batch, cfg)
        d_t, info_t = lwh_loss_grad(TORCH.asarray(cache_n.out), bt, cfg)
        worst["d_out"] = max(worst["d_out"], _rel(d_n, to_numpy(d_t)))
        for key in info_n:
            worst["losses"] = max(worst["losses"], _rel(info_n[key], to_numpy(info_t[key])))
        # The backward pass on the same forward cache and output gradient.
        same = ForwardCache(
            *([TORCH.asarray(x) for x in part] for part in cache_n[:2]), TORCH.asarray(cache_n.out)
        )
        g_n = r.net.backward(cache_n, d_n, r.groups).copy()
        g_t = to_numpy(net_t.backward(same, TORCH.asarray(d_n), r.groups))
        rel = np.linalg.norm(g_n - g_t, axis=-1) / np.linalg.norm(g_n, axis=-1)
        worst["backward"] = max(worst["backward"], float(rel.max()))
        # Adam on the same gradient: the same fused kernel, bit for bit (clipping's norm sums
        # in another order: within float32 rounding).
        grad = torch.from_numpy(g_n[0].copy())
        flat0, state0 = net_t.flat.clone(), {k: v.clone() for k, v in opt_t.state.items()}
        FlatAdam(flat0, cfg.lr, cfg.amsgrad, cfg.max_grad_norm, state=state0).step(grad.clone())
        host = r.net.flat.copy()
        FlatAdam(
            host, cfg.lr, cfg.amsgrad, cfg.max_grad_norm, state={k: v.clone() for k, v in r.opt.state.items()}
        ).step(grad.numpy().copy())
        if cfg.max_grad_norm == 0:
            assert np.array_equal(flat0.numpy(), host)
        else:
            np.testing.assert_allclose(flat0.numpy(), host, rtol=1e-6, atol=1e-9)
        # The whole update from the same state: the policy and entropy terms within 1e-5.
        whole_n = update(r.net, r.opt, batch, cfg, r.groups)
        whole_t = update(net_t, opt_t, bt, cfg, r.groups)
        for key in ("loss/policy", "loss/entropy"):
            worst["whole update losses"] = max(worst["whole update losses"], _rel(whole_n[key], whole_t[key]))
    assert max(worst.values()) < 1e-5, worst


def _train(ctxs: list[RunContext], iterations: int, cfg: LwHConfig | None = None) -> LwHRunner:
    runner = LwHRunner(cfg or LwHConfig(), ctxs)
    for _ in range(iterations):
        runner.iterate()
    return runner


def test_a_torch_member_equals_its_run_alone_bit_for_bit():
    members = [
        _ctx(TORCH, seed=s, sigma_h=sh, beta=b)
        for s, sh, b in ((0, 0.3, 5e-5), (1, 0.4, 1e-4), (2, 0.5, 0.0))
    ]
    pop, alone = LwHRunner(LwHConfig(), members), LwHRunner(LwHConfig(), [members[1]])
    for _ in range(40):
        assert pop.iterate()[1] == alone.iterate()[0]
    assert torch.equal(pop.net.params[1], alone.net.params[0])
    assert isinstance(pop.net.flat, torch.Tensor)


def test_a_torch_seed_retrains_identically_and_seeds_differ():
    a, b, c = (_train([_ctx(TORCH, seed=s)], 25) for s in (4, 4, 5))
    assert torch.equal(a.net.params, b.net.params)
    assert not torch.equal(a.net.params, c.net.params)


def test_a_torch_run_resumed_from_its_state_continues_exactly():
    ctxs = [_ctx(TORCH, seed=0), _ctx(TORCH, seed=1, sigma_h=0.3)]
    straight = _train(ctxs, 30)
    first = _train(ctxs, 15)
    states = [first.state_dict(k) for k in range(2)]
    # Checkpoints hold numpy arrays and CPU tensors whatever the device.
    assert isinstance(states[0]["net"]["flat"], np.ndarray)
    assert all(v.device.type == "cpu" for v in states[0]["optimizer"].values())
    resumed = LwHRunner(LwHConfig(), ctxs)
    resumed.load_state_dict(states)
    for _ in range(15):
        resumed.iterate()
    assert torch.equal(resumed.net.params, straight.net.params)
    removed = _train(ctxs, 15)
    removed.remove([0])
    alone = _train([ctxs[1]], 15)
    for _ in range(10):
        assert removed.iterate()[0] == alone.iterate()[0]


def test_torch_evaluation_policy_returns_host_actions():
    runner = _train([_ctx(TORCH)], 1)
    act = runner.eval_policy(0)(np.zeros((5, runner.net.obs_dim), np.float32), np.ones(5, bool))
    assert isinstance(act, np.ndarray) and act.shape == (5, 2)
    np.testing.assert_allclose(
        act, runner.net.member(0).forward(torch.zeros(1, 5, runner.net.obs_dim)).mu[0].numpy()
    )


# ---------------------------------------------------------------- engine= as a run setting
@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["engine=torch", f"engine.device={'cuda:99' if torch.cuda.is_available() else 'cuda'}"],
         "is not available for engine=torch"),
        (["engine=numpy", "engine.device=cuda:0"], "engine=numpy runs on the CPU only"),
        (["engine.name=jax"], "unknown engine 'jax'; valid engines: ['numpy', 'torch', 'auto']"),
        (["engine=torch", "algo=ddpgfd"], "algo=ddpgfd runs on engine=numpy, not engine=torch"),
        (["engine=torch", "algo=pofd", "prior=none"], "algo=pofd runs on engine=numpy, not engine=torch"),
        (["engine=torch", "algo.runner=async"], "algo.runner=async (worker processes) is numpy's"),
        (["engine=torch", "algo.policy_loss=ppo"], "algo.policy_loss=ppo runs on engine=numpy"),
        (["engine=torch", "env=gym", "env.id=Pendulum-v1", "algo=a3c"], "env=gym runs on engine=numpy"),
    ],
)  # fmt: skip
def test_bad_engine_settings_are_refused_before_anything_is_written(tmp_path, overrides, message):

    from lwh.errors import ConfigError
    from lwh.train import train

    with pytest.raises(ConfigError, match=re.escape(message)):
        train(make_cfg(*TINY, *overrides), run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert not list(tmp_path.iterdir())


def test_engine_torch_trains_a_run_keyed_apart_from_numpy(tmp_path):

    from lwh.config import flatten, validate
    from lwh.identity import run_key
    from lwh.train import train

    result = train(
        make_cfg(*TINY, "tracking=none", "engine=torch"), run_dir=tmp_path / "run", launch_dir=tmp_path
    )
    assert 0.0 <= result["eval/success_rate"] <= 1.0
    assert validate(make_cfg(*TINY, "engine=auto")).engine == (
        Engine("torch", "cuda:0") if torch.cuda.is_available() else Engine("numpy", "cpu")
    )
    keys = {
        e: run_key(flatten(make_cfg(*TINY, *e)))
        for e in [(), ("engine=numpy",), ("engine=torch",), ("engine=auto",)]
    }
    assert keys[()] == keys[("engine=numpy",)] != keys[("engine=torch",)]
    # auto is keyed as what it picks here (numpy without a GPU, torch on one).
    assert keys[("engine=auto",)] == keys[("engine=torch",) if torch.cuda.is_available() else ()]


def test_a_population_too_large_for_the_device_is_refused_before_anything_is_written(tmp_path, monkeypatch):

    from lwh.algos import ALGOS
    from lwh.config import validate
    from lwh.engine import memory
    from lwh.errors import ConfigError
    from lwh.train import Job, train_population

    s = validate(make_cfg(*TINY, "engine=torch"))
    per_member = ALGOS["lwh"].member_bytes(s.algo, s.context)
    assert 1 * 2**20 < per_member < 64 * 2**20  # a few MiB: parameters, Adam, activations
    monkeypatch.setattr(memory, "free_bytes", lambda engine: int(2.5 * per_member / memory.HEADROOM))
    jobs = [
        Job(make_cfg(*TINY, "engine=torch", f"seed={k}", "tracking=none"), tmp_path / f"r{k}")
        for k in range(3)
    ]
    outcomes = train_population(jobs, tmp_path)
    assert all(isinstance(o.error, ConfigError) for o in outcomes)
    assert "a population of 3 members needs about" in str(outcomes[0].error)
    assert "at most 2 members fit (hydra.launcher.max_members=2)" in str(outcomes[0].error)
    assert not [p for p in tmp_path.iterdir()], "nothing is written"
    # Two fit.
    assert all(o.error is None for o in train_population(jobs[:2], tmp_path))


@pytest.mark.parametrize("engine", [NUMPY, TORCH], ids=["numpy", "torch"])
def test_a_population_is_evaluated_in_one_call_a_step_with_each_members_own_outcomes(engine):
    from lwh.evaluation import evaluate_policies
    from lwh.runs.rollout import MemberPolicy

    runner = _train([_ctx(engine, seed=s) for s in range(3)], 2)
    policies = [runner.eval_policy(k) for k in range(3)]
    assert all(isinstance(p, MemberPolicy) for p in policies)
    shapes: list[tuple[int, ...]] = []

    def counted(obs: np.ndarray) -> np.ndarray:
        shapes.append(obs.shape)
        return runner._mean_actions(obs)

    together = evaluate_policies(
        [MemberPolicy(counted, k, 3) for k in range(3)], runner.ctxs[0].params, 10, 7
    )
    steps = max(int(st.lengths.max()) for st in together)
    assert shapes == [(3, 10, runner.net.obs_dim)] * steps  # every member, one call a step
    # Each member's outcomes are those it gets evaluated alone.
    alone = [
        evaluate_policies([lambda o, s, p=p: p(o, s)], runner.ctxs[0].params, 10, 7)[0] for p in policies
    ]
    for a, b in zip(together, alone, strict=True):
        assert np.array_equal(a.returns, b.returns) and np.array_equal(a.lengths, b.lengths)
        assert np.array_equal(a.success, b.success)


@pytest.mark.parametrize("engine", [NUMPY, TORCH], ids=["numpy", "torch"])
def test_members_with_their_own_lr_and_entropy_coef_train_as_their_runs_alone(engine):
    """PBT's per-member lr and entropy coefficient: set on members 1 and 2 of a population,
    each member trains exactly as its run alone configured with them; a removal and a
    resume from the members' states keep them."""
    ctxs = [_ctx(engine, seed=s) for s in range(3)]
    own = {1: {"lr": 2e-4, "entropy_coef": 0.0125}, 2: {"lr": 8e-5, "entropy_coef": 0.0}}
    pop = LwHRunner(LwHConfig(), ctxs)
    for k, settings in own.items():
        pop.set_member_settings(k, **settings)
    assert pop.member_settings(1) == {"sigma_h": 0.4, "beta": 5e-5, "lr": 2e-4, "entropy_coef": 0.0125}
    alone = {k: LwHRunner(LwHConfig(**own.get(k, {})), [ctxs[k]]) for k in range(3)}
    for _ in range(12):
        out = pop.iterate()
        for k, runner in alone.items():
            assert out[k] == runner.iterate()[0], k
    states = [pop.state_dict(k) for k in range(3)]
    assert states[2]["settings"]["lr"] == 8e-5
    resumed = LwHRunner(LwHConfig(), ctxs)
    resumed.load_state_dict(states)
    assert [resumed.member_settings(k) for k in range(3)] == [pop.member_settings(k) for k in range(3)]
    pop.remove([0])
    assert pop.member_settings(0)["lr"] == 2e-4 and pop.member_settings(1)["entropy_coef"] == 0.0
    for _ in range(5):
        out, again = pop.iterate(), resumed.iterate()
        assert out == again[1:]
        assert out[1] == alone[2].iterate()[0]
