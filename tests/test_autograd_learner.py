"""The autograd learner (``algo.learner=autograd``) in the synchronous runner: populations stay
honest (a member is its run alone, bit for bit in eager mode), seeds retrain identically,
resumes continue exactly, settings are refused early, and the compiled learner agrees with
the eager one without recompiling when PBT changes a member's settings."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.engine import Engine
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext

EAGER = {"learner": "autograd", "compile": False}
NUMPY = Engine()
MEMBERS = ((0, 0.3, 5e-5), (1, 0.4, 1e-4), (2, 0.5, 0.0))


def _ctx(engine: Engine = NUMPY, prior: bool = True, **kw) -> RunContext:
    base = RunContext(
        make_params("paper"), "sparse", "naive" if prior else "none", 0.4, False,
        NaiveLegs() if prior else None, 5e-5, 4, 0, engine=engine,
    )  # fmt: skip
    return dataclasses.replace(base, **kw)


def _members(engine: Engine = NUMPY, prior: bool = True) -> list[RunContext]:
    return [_ctx(engine, prior, seed=s, sigma_h=h, beta=b) for s, h, b in MEMBERS]


@pytest.mark.parametrize(
    ("overrides", "prior"),
    [({"update": "sequential"}, True), ({"update": "a3c"}, True), ({"update": "sequential"}, False),
     ({"policy_loss": "ppo", "ppo_epochs": 2, "minibatches": 2}, True)],
)  # fmt: skip
def test_each_member_is_its_run_alone_bit_for_bit(overrides, prior):
    cfg = LwHConfig(**EAGER, use_prior=prior, **overrides)
    members = _members(prior=prior)
    pop = LwHRunner(cfg, members)
    alone = [LwHRunner(cfg, [m]) for m in members]
    for _ in range(12):
        together = pop.iterate()
        for k, run in enumerate(alone):
            assert together[k] == run.iterate()[0]
    for k, run in enumerate(alone):
        assert torch.equal(pop.learner.flat[k], run.learner.flat[0])


def test_a_seed_retrains_identically_and_seeds_differ():
    runs = []
    for seed in (4, 4, 5):
        r = LwHRunner(LwHConfig(**EAGER), [_ctx(seed=seed)])
        for _ in range(10):
            r.iterate()
        runs.append(r.learner.flat)
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])


def test_a_resumed_population_continues_exactly_and_a_removal_leaves_the_others_alone():
    cfg = LwHConfig(**EAGER)
    members = _members()[:2]
    straight = LwHRunner(cfg, members)
    first = LwHRunner(cfg, members)
    for _ in range(8):
        straight.iterate(), first.iterate()
    states = [first.state_dict(k) for k in range(2)]
    assert sorted(states[0]["net"]["params"]) == sorted(n for n, _ in first.learner.module.named_parameters())
    resumed = LwHRunner(cfg, members)
    resumed.load_state_dict(states)
    for _ in range(6):
        assert resumed.iterate() == straight.iterate()
    assert torch.equal(resumed.learner.flat, straight.learner.flat)
    straight.remove([0])
    alone = LwHRunner(cfg, [members[1]])
    alone.load_state_dict([resumed.state_dict(1)])
    for _ in range(6):
        assert straight.iterate()[0] == alone.iterate()[0]


def test_members_with_their_own_lr_and_entropy_coef_train_as_their_runs_alone():
    cfg = LwHConfig(**EAGER)
    members = _members()[:2]
    pop = LwHRunner(cfg, members)
    pop.set_member_settings(1, lr=3e-4, entropy_coef=0.05)
    alone = LwHRunner(dataclasses.replace(cfg, lr=3e-4, entropy_coef=0.05), [members[1]])
    for _ in range(8):
        assert pop.iterate()[1] == alone.iterate()[0]
    assert pop.member_settings(1)["lr"] == 3e-4 and pop.member_settings(1)["entropy_coef"] == 0.05
    pop.copy_member(1, 0)
    assert torch.equal(pop.learner.flat[0], pop.learner.flat[1])


def test_a_checkpoint_of_one_learner_is_refused_by_the_other_with_what_to_do():
    auto = LwHRunner(LwHConfig(**EAGER), [_ctx()])
    hand = LwHRunner(LwHConfig(), [_ctx()])
    to_autograd = "written by the autograd learner; resume it with algo.learner=autograd"
    with pytest.raises(ValueError, match=to_autograd):
        hand.load_state_dict([auto.state_dict(0)])
    to_handwritten = r"not the autograd learner's\); resume it with the learner that wrote it"
    with pytest.raises(ValueError, match=to_handwritten):
        auto.load_state_dict([hand.state_dict(0)])


def test_a_trunk_of_other_widths_with_layer_norm_trains():
    cfg = LwHConfig(**EAGER, hidden="64-32", activation="tanh", layer_norm=True)
    r = LwHRunner(cfg, [_ctx()])
    kinds = [type(m) for m in r.learner.module.trunk]
    assert kinds == [nn.Linear, nn.LayerNorm, nn.Tanh, nn.Linear, nn.LayerNorm, nn.Tanh]
    assert r.learner.module.head.in_features == 32
    before = r.learner.flat.clone()
    losses = [r.iterate()[0] for _ in range(3)]
    assert all(np.isfinite(v) for step in losses for v in step.values())
    assert not torch.equal(before, r.learner.flat)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"learner": "jax"}, "algo.learner='jax' is not allowed; choose one of ['autograd', 'handwritten']"),
        ({**EAGER, "hidden": "64-0"}, "algo.hidden='64-0' must be widths >= 1 joined by '-'"),
        ({**EAGER, "hidden": "wide"}, "algo.hidden='wide' must be widths >= 1 joined by '-'"),
        ({**EAGER, "activation": "swish"}, "algo.activation='swish' is not allowed; choose one of"),
        ({"hidden": "64-64"}, "algo.hidden='64-64' needs algo.learner=autograd"),
        ({"layer_norm": True}, "algo.layer_norm=True needs algo.learner=autograd"),
    ],
)
def test_bad_learner_settings_are_refused_naming_them(overrides, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        LwHConfig(**overrides)


def test_the_torch_engine_runs_the_autograd_learner_on_its_tensors():
    engine = Engine("torch", "cpu")
    cfg = LwHConfig(**EAGER)
    pop = LwHRunner(cfg, _members(engine)[:2])
    alone = LwHRunner(cfg, [_members(engine)[1]])
    for _ in range(5):
        assert pop.iterate()[1] == alone.iterate()[0]
    act = pop.eval_policy(1)(np.zeros((3, pop.obs_dim), np.float32), np.ones(3, bool))
    assert isinstance(act, np.ndarray) and act.shape == (3, 2)


@pytest.mark.e2e  # compiles the update and acting graphs (about a minute on 2 cores)
def test_the_compiled_learner_equals_the_eager_one_and_pbt_changes_recompile_nothing():
    from lwh.algos.graphs import DirectGraph

    members = _members()[:2]
    compiled = LwHRunner(LwHConfig(learner="autograd", compile=True), members)
    eager = LwHRunner(LwHConfig(**EAGER), members)
    for _ in range(2):
        compiled.iterate()
    eager.load_state_dict([compiled.state_dict(k) for k in range(2)])
    # One update from the same state: the same mathematics within float32 rounding.
    compiled.iterate(), eager.iterate()
    diff = (compiled.learner.flat - eager.learner.flat).abs().max() / eager.learner.flat.abs().max()
    assert float(diff) < 1e-6
    graphs = [g for g in vars(compiled.learner).values() if isinstance(g, DirectGraph)]
    assert graphs and all(g.fallbacks == 0 for g in graphs)  # every graph traced, none through Dynamo

    def compiled_count() -> int:
        return sum(len(g.graphs) for g in graphs)

    before = compiled_count()
    assert before >= 2  # at least the update and the acting pass
    compiled.set_member_settings(0, lr=2e-4, entropy_coef=0.02, sigma_h=0.2, beta=1e-4)
    for _ in range(3):
        compiled.iterate()
    assert compiled_count() == before  # the settings are inputs: nothing compiled again
    compiled.remove([0])
    for _ in range(3):
        compiled.iterate()
    grown = compiled_count()
    assert before < grown <= 2 * before  # the new member count: each graph once
    for _ in range(2):
        compiled.iterate()
    assert compiled_count() == grown
    # The evaluation's pass is one member's graph, the same for each member and alone: bit for bit.
    pair = LwHRunner(LwHConfig(learner="autograd", compile=True), members)
    alone = LwHRunner(LwHConfig(learner="autograd", compile=True), members[1:])
    alone.learner.flat = pair.learner.flat[1:].clone()
    obs = np.random.default_rng(0).random((2, 100, pair.obs_dim), dtype=np.float32)
    together = pair.learner.forward(obs, each=True)
    by_itself = alone.learner.forward(obs[1:], each=True)
    for a, b in zip(together, by_itself, strict=True):
        np.testing.assert_array_equal(a[1], b[0])


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason="no CUDA device here: the CUDA-graph capture runs on a GPU"
)
def test_on_cuda_the_compiled_learner_captures_cuda_graphs_and_equals_eager():
    engine = Engine("torch", "cuda")
    members = _members(engine)[:2]
    compiled = LwHRunner(LwHConfig(learner="autograd", compile=True), members)
    eager = LwHRunner(LwHConfig(**EAGER), members)
    for _ in range(3):
        compiled.iterate()
    eager.load_state_dict([compiled.state_dict(k) for k in range(2)])
    compiled.iterate(), eager.iterate()
    diff = (compiled.learner.flat - eager.learner.flat).abs().max() / eager.learner.flat.abs().max()
    assert float(diff) < 1e-5
    assert compiled.learner.flat.device.type == "cuda"


@pytest.mark.parametrize(
    ("loss", "needle"),
    [
        (lambda heads, batch, c: heads.value, r"the loss must return \(total, metrics dict\), got Tensor"),
        (lambda heads, batch, c: (heads.value, {}), r"total must be a scalar \(a 0-dim tensor\), got \(3,\)"),
        (lambda heads, batch, c: (batch["returns"].sum(), {}), "does not depend on the network's parameters"),
        (
            lambda heads, batch, c: (heads.value.sum(), {"loss/v": heads.value.detach()}),
            r"metric 'loss/v' must be a scalar \(a 0-dim tensor\), got \(3,\)",
        ),
    ],
)
def test_a_loss_that_is_not_a_scalar_is_refused_naming_what_is_wrong(loss, needle):
    from lwh.algos.learner import check_loss
    from lwh.algos.network import ActorCriticNet

    with pytest.raises(ValueError, match=needle):
        check_loss(ActorCriticNet(22, 2, (8,)), loss, 22, 2)
    with pytest.raises(ValueError, match="first layer takes 21 inputs, the observation has 22"):
        check_loss(ActorCriticNet(21, 2, (8,)), loss, 22, 2)
    LwHRunner.check_learning_rule(LwHConfig(**EAGER), _ctx())  # LwH's own passes
