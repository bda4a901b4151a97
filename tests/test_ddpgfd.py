"""DDPGfD: the update against a plain DDPG written with torch modules, n-step targets
against brute force, the demo share, populations, resumption and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from lwh.algos import ALGOS, RunContext
from lwh.algos.ddpgfd import DDPGfDRunner, Nets, ddpgfd_update
from lwh.algos.ddpgfd_config import DDPGfDConfig
from lwh.algos.replay import PrioritizedReplay, Sample
from lwh.envs import make_params
from lwh.priors import NaiveLegs

OBS, ACT = 5, 2


@pytest.fixture(autouse=True)
def _demo_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LWH_DEMO_CACHE", str(tmp_path / "demos"))


def _batch(rng: np.random.Generator, K: int = 1, B: int = 32, demo: bool = False) -> Sample:
    f = np.float32
    return Sample(
        index=np.zeros((K, B), np.int64),
        obs=rng.standard_normal((K, B, OBS)).astype(f),
        action=rng.uniform(-1, 1, (K, B, ACT)).astype(f),
        reward=rng.standard_normal((K, B)).astype(f),
        next_obs=rng.standard_normal((K, B, OBS)).astype(f),
        terminated=rng.random((K, B)) < 0.2,
        nstep_return=rng.standard_normal((K, B)).astype(f),
        nstep_obs=rng.standard_normal((K, B, OBS)).astype(f),
        nstep_discount=rng.uniform(0, 1, (K, B)).astype(f),
        weight=np.ones((K, B), f),
        demo=np.full((K, B), demo),
    )


def _modules(net, k: int = 0) -> nn.Sequential:
    """A torch nn.Sequential of its own (Linear, ReLU, ..., Tanh) with member k's weights of
    a StackedMLP."""
    state = net.member_state(k)
    layers: list[nn.Module] = []
    names = [n[: -len(".weight")] for n in state if n.endswith(".weight")]
    for i, name in enumerate(names):
        W, b = torch.from_numpy(state[f"{name}.weight"]), torch.from_numpy(state[f"{name}.bias"])
        lin = nn.Linear(W.shape[1], W.shape[0])
        with torch.no_grad():
            lin.weight.copy_(W)
            lin.bias.copy_(b)
        layers.append(lin)
        if i < len(names) - 1:
            layers.append(nn.ReLU())
    if net.out == "tanh":
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


def _flat(module: nn.Module) -> np.ndarray:
    return np.concatenate([p.detach().numpy().ravel() for p in module.parameters()])


def _flat_member(net, k: int = 0) -> np.ndarray:
    return np.concatenate([v.ravel() for v in net.member_state(k).values()])


def test_no_demos_one_step_no_regularisation_is_exactly_plain_ddpg():
    """The textbook DDPG update (Lillicrap et al. 2016), written with nn.Linear, MSE and
    torch.optim.Adam, against ``ddpgfd_update`` with lambda_n = 0, L2 = 0, unit weights."""
    cfg = DDPGfDConfig(use_demos=False, n_step=1, lambda_n=0.0, l2=0.0, per_alpha=0.0, hidden=[16, 16])
    rng = np.random.default_rng(0)
    nets = Nets(cfg, OBS, ACT, [np.random.default_rng(1)])
    actor, critic = _modules(nets.actor), _modules(nets.critic)
    actor_t, critic_t = _modules(nets.actor_target), _modules(nets.critic_target)
    a_opt = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr)
    c_opt = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr)
    for step in range(5):
        batch = _batch(rng)
        ddpgfd_update(nets, batch, cfg)
        s, a, r = (torch.from_numpy(x[0]) for x in (batch.obs, batch.action, batch.reward))
        s2, done = torch.from_numpy(batch.next_obs[0]), torch.from_numpy(batch.terminated[0]).float()
        with torch.no_grad():
            y = r + cfg.gamma * (1 - done) * critic_t(torch.cat([s2, actor_t(s2)], -1))[:, 0]
        c_loss = nn.functional.mse_loss(critic(torch.cat([s, a], -1))[:, 0], y)
        c_opt.zero_grad()
        c_loss.backward()
        c_opt.step()
        a_loss = -critic(torch.cat([s, actor(s)], -1)).mean()
        a_opt.zero_grad()
        a_loss.backward()
        a_opt.step()
        with torch.no_grad():
            for tgt, src in ((actor_t, actor), (critic_t, critic)):
                for pt, p in zip(tgt.parameters(), src.parameters(), strict=True):
                    pt.mul_(1 - cfg.tau).add_(cfg.tau * p)
        for mine, ref in ((nets.actor, actor), (nets.critic, critic), (nets.critic_target, critic_t)):
            np.testing.assert_allclose(
                _flat_member(mine), _flat(ref), rtol=1e-5, atol=1e-6, err_msg=f"step {step}"
            )


def test_priorities_are_td_error_action_gradient_eps_and_demo_bonus():
    cfg = DDPGfDConfig(hidden=[8], lambda_a=0.5, priority_eps=1e-3, demo_bonus=2.0)
    rng = np.random.default_rng(2)
    batch = _batch(rng, demo=False)
    demo_batch = batch._replace(demo=np.ones_like(batch.demo))
    _, p_agent = ddpgfd_update(Nets(cfg, OBS, ACT, [np.random.default_rng(3)]), batch, cfg)
    _, p_demo = ddpgfd_update(Nets(cfg, OBS, ACT, [np.random.default_rng(3)]), demo_batch, cfg)
    np.testing.assert_allclose(p_demo - p_agent, 2.0, rtol=1e-6)
    assert (p_agent >= 1e-3).all()


def _replay_by_hand() -> tuple[PrioritizedReplay, dict]:
    """A memory with 2 demo envs (stride 2) and J = 2 agent envs in a ring of 4 rows."""
    T, E = 5, 2
    reward = np.arange(T * E, dtype=np.float32) + 1.0
    term = np.zeros(T * E, bool)
    trunc = np.zeros(T * E, bool)
    term[4] = True  # demo env 0 ends (terminal) at its step 2
    trunc[5] = True  # demo env 1 is truncated at its step 2
    demos = {
        "obs": np.zeros((T * E, 3), np.float32),
        "action": np.zeros((T * E, 2), np.float32),
        "reward": reward,
        "next_obs": np.arange(T * E, dtype=np.float32)[:, None].repeat(3, 1),
        "terminated": term,
        "truncated": trunc,
    }
    mem = PrioritizedReplay(1, 3, 2, capacity=8, num_envs=2, demos=[demos], demo_stride=E, alpha=1.0)
    return mem, demos


def test_nstep_targets_stop_at_episode_ends_and_bootstrap_only_on_truncation():
    mem, _ = _replay_by_hand()
    g = 0.5
    idx = np.array([[0, 1, 2, 6, 8]])  # slots 0..9 are demos
    ret, last, disc = mem._nstep(idx, 3, g)
    # slot 0 (env 0): 0, 2, 4 -> terminal at 4: r 1 + .5*3 + .25*5, no bootstrap
    # slot 1 (env 1): 1, 3, 5 -> truncated at 5: bootstrap from next_obs[5] with .5**3
    # slot 2: 2, 4 (terminal) ; slot 6: 6, 8 (demos end at 9) ; slot 8: 8 only
    np.testing.assert_allclose(ret[0], [1 + 0.5 * 3 + 0.25 * 5, 2 + 0.5 * 4 + 0.25 * 6, 3 + 0.5 * 5,
                                        7 + 0.5 * 9, 9])  # fmt: skip
    np.testing.assert_array_equal(last[0], [4, 5, 4, 8, 8])
    np.testing.assert_allclose(disc[0], [0.0, 0.125, 0.0, 0.25, 0.5])
    # The agent ring: rows are written in order and wrap; lookahead stops at the newest row.
    for step in range(6):  # rows 0..3 then 0, 1 again: row 2 is now the oldest
        r = np.full((1, 2), 100.0 + step, np.float32)
        ended = np.array([[step == 1, False]])
        mem.add(np.zeros((1, 2, 3)), np.zeros((1, 2, 2)), r, np.full((1, 2, 3), step), ended, ended)
    base = mem.demo_size
    slot = np.array([[base + 2 * 2 + 1, base + 2 * 3, base + 2 * 1]])  # row 2 env 1, row 3 env 0, row 1 env 0
    ret, last, disc = mem._nstep(slot, 3, g)
    # row 2 = step 2, row 3 = step 3, row 0 = step 4, row 1 = step 5 (the newest)
    np.testing.assert_allclose(ret[0], [102 + 0.5 * 103 + 0.25 * 104, 103 + 0.5 * 104 + 0.25 * 105, 105])
    np.testing.assert_array_equal(last[0], [base + 1, base + 2, base + 2])
    np.testing.assert_allclose(disc[0], [0.125, 0.125, 0.5])


def test_the_demo_share_of_batches_rises_with_the_demo_bonus():
    shares = []
    for bonus in (0.0, 0.3, 3.0):
        mem, _ = _replay_by_hand()
        for _ in range(4):
            mem.add(np.zeros((1, 2, 3)), np.zeros((1, 2, 2)), np.zeros((1, 2)), np.zeros((1, 2, 3)),
                    np.zeros((1, 2), bool), np.zeros((1, 2), bool))  # fmt: skip
        # Every slot at priority 0.1 + its demo bonus, as an update would set them.
        all_slots = np.arange(mem.demo_size + mem.agent_size)[None]
        mem.update_priorities(all_slots, 0.1 + bonus * (all_slots < mem.demo_size))
        rng = [np.random.default_rng(0)]
        demo = np.concatenate([mem.sample(64, rng, 1, 0.99, 0.6).demo.ravel() for _ in range(20)])
        shares.append(demo.mean())
    assert shares[0] == pytest.approx(10 / 18, abs=0.02)  # in proportion to the counts
    assert shares[0] < shares[1] < shares[2]
    assert shares[2] == pytest.approx(10 * 3.1 / (10 * 3.1 + 8 * 0.1), abs=0.02)


def _ctxs(seeds, prior: str = "senavo", num_envs: int = 4) -> list[RunContext]:
    base = RunContext(make_params("paper"), "sparse", prior, 0.4, False, NaiveLegs(), 5e-5, num_envs, 0)
    return [dataclasses.replace(base, seed=s) for s in seeds]


SMALL = DDPGfDConfig(demo_transitions=3000, hidden=[32, 32], batch_size=16, learning_starts=40,
                     updates_per_step=0.5, buffer_size=400)  # fmt: skip


def test_each_member_follows_its_run_alone_and_a_resumed_run_continues_exactly():
    pop = DDPGfDRunner(SMALL, _ctxs([0, 1, 2]))
    pop_out = [pop.iterate() for _ in range(150)]  # the ring wraps (400 / 4 rows)
    assert pop.updates == (150 * 4 - 40) * 0.5
    for k, seed in enumerate([0, 1, 2]):
        alone = DDPGfDRunner(SMALL, _ctxs([seed]))
        out = [alone.iterate()[0] for _ in range(150)]
        got = np.array([o[k].get("loss/critic_1step", 0.0) for o in pop_out])
        want = np.array([o.get("loss/critic_1step", 0.0) for o in out])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7, err_msg=f"member {k}")
        np.testing.assert_allclose(_flat_member(pop.nets.actor, k), _flat_member(alone.nets.actor), atol=1e-5)
    # Resume member 1 alone from its state, and the population from all three.
    states = [pop.state_dict(k) for k in range(3)]
    after = [pop.iterate() for _ in range(20)]
    again = DDPGfDRunner(SMALL, _ctxs([0, 1, 2]))
    again.load_state_dict(states)
    redo = [again.iterate() for _ in range(20)]
    for a, b in zip(after, redo, strict=True):
        for k in range(3):
            assert a[k] == b[k]
    np.testing.assert_array_equal(again.memory.obs, pop.memory.obs)
    np.testing.assert_array_equal(again.memory.tree.sums, pop.memory.tree.sums)


def test_a_removed_member_leaves_the_others_exactly_as_they_were():
    pop = DDPGfDRunner(SMALL, _ctxs([0, 1, 2]))
    ref = DDPGfDRunner(SMALL, _ctxs([0, 2]))
    for _ in range(60):
        pop.iterate()
        ref.iterate()
    pop.remove([1])
    for _ in range(30):
        a, b = pop.iterate(), ref.iterate()
        for k in range(2):
            for key in a[k]:
                assert a[k][key] == pytest.approx(b[k][key], rel=1e-5, abs=1e-7)
    assert pop.members == 2


def test_pretraining_runs_on_the_demonstrations_before_the_first_step():
    cfg = dataclasses.replace(SMALL, pretrain_updates=7)
    run = DDPGfDRunner(cfg, _ctxs([0]))
    out = run.iterate()
    assert run.updates == 7 and run.global_steps == 4
    assert out[0]["loss/demo_share"] == 1.0  # only demonstrations exist yet
    run.iterate()
    assert run.updates == 7  # learning starts after 40 agent steps


def test_a_checkpoint_on_other_demonstrations_is_refused():
    run = DDPGfDRunner(SMALL, _ctxs([0]))
    state = run.state_dict(0)
    state["demo_digest"] = "f" * 64
    with pytest.raises(ValueError, match="trained on demonstrations ffffffffffff"):
        DDPGfDRunner(SMALL, _ctxs([0])).load_state_dict([state])


def test_ddpgfd_without_a_demonstrator_and_ddpg_with_one_are_refused():
    with pytest.raises(ValueError, match="prior=none gives none; set prior=senavo or prior=naive"):
        ALGOS["ddpgfd"].check(ALGOS["ddpgfd"].defaults, _ctxs([0], prior="none")[0])
    with pytest.raises(ValueError, match="algo=ddpg learns without demonstrations; drop prior=naive"):
        ALGOS["ddpg"].check(ALGOS["ddpg"].defaults, _ctxs([0], prior="naive")[0])
    plain = dataclasses.replace(ALGOS["ddpg"].defaults, pretrain_updates=5)
    with pytest.raises(
        ValueError, match=r"pretrain_updates=5 pre-trains on demonstrations; algo=ddpg has none"
    ):
        ALGOS["ddpg"].check(plain, _ctxs([0], prior="none")[0])
    with pytest.raises(ValueError, match=r"algo.noise='pink' is not allowed"):
        DDPGfDConfig(noise="pink")
    with pytest.raises(ValueError, match=r"algo.hidden=\[\] must be"):
        DDPGfDConfig(hidden=[])
