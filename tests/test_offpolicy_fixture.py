"""The off-policy learners' networks (``lwh.algos.network.StackedMLP``: one module, K members'
parameters stacked, ``vmap`` of ``functional_call``) compute what the per-layer batched
networks they replaced computed: started from each recorded state on each recorded input,
DDPGfD's update (critic, actor, targets, priorities) and POfD's discriminator step equal the
recording (``tests/fixtures/record_offpolicy.py``) within 1e-5 relative."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lwh.algos.ddpgfd import Nets, ddpgfd_update
from lwh.algos.ddpgfd_config import DDPGfDConfig
from lwh.algos.pofd import Discriminator, POfDConfig
from lwh.algos.replay import Sample

FIXTURE = Path(__file__).parent / "fixtures" / "offpolicy_updates.npz"
RTOL = 1e-5
K, OBS, ACT = 2, 22, 2


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as f:
        return {k: f[k] for k in f.files}


def _rel(new: np.ndarray, old: np.ndarray) -> float:
    """The largest difference relative to the largest magnitude, per member (first axis)."""
    new, old = np.asarray(new, np.float64), np.asarray(old, np.float64)
    axes = tuple(range(1, old.ndim)) if old.ndim > 1 else None
    scale = np.maximum(np.abs(old).max(axis=axes), 1e-30)
    return float((np.abs(new - old).max(axis=axes) / scale).max())


def _layers(f: dict[str, np.ndarray], prefix: str, u: int | None, n: int) -> list[np.ndarray]:
    return [f[f"{prefix}/{i}"] if u is None else f[f"{prefix}/{i}"][u] for i in range(n)]


def _load(net, opt, f, prefix: str, opt_prefix: str | None, u: int | None) -> None:
    """A recorded state (per layer, (K, in, out) weights) into a StackedMLP and its Adam."""
    n = len(net.layout.names)
    layers = _layers(f, prefix, u, n)
    for k in range(K):
        net.load_member([t[k] for t in layers], k)
    if opt_prefix is None:
        return
    moments = _layers(f, opt_prefix, u, 2 * n)
    step = f[f"{opt_prefix}/step"] if u is None else f[f"{opt_prefix}/step"][u]
    from lwh.algos.network import adam_load_member

    for k in range(K):
        per_layer = [{"exp_avg": moments[2 * i][k], "exp_avg_sq": moments[2 * i + 1][k]} for i in range(n)]
        adam_load_member(opt, net, {"step": float(step), "moments": per_layer if step else [None] * n}, k)


def _worst(net, f, prefix: str, u: int | None) -> float:
    """How far a StackedMLP's parameters are from a recorded state."""
    from lwh.algos.network import linear_layers

    n = len(net.layout.names)
    layers = _layers(f, prefix, u, n)
    worst = 0.0
    for k in range(K):
        want = linear_layers(net.layout, [t[k] for t in layers])
        have = net.member_state(k)
        worst = max(worst, max(_rel(have[name][None], want[name][None]) for name in want))
    return worst


def _after(f, key: str, u: int, updates: int) -> tuple[str, int | None]:
    """Where the state after update u is recorded: the next update's start, or the end."""
    return (f"{key.replace('start/', 'end/')}", None) if u == updates - 1 else (key, u + 1)


def test_ddpgfd_updates_equal_the_recording(recorded):
    f = {k[len("ddpgfd/") :]: v for k, v in recorded.items() if k.startswith("ddpgfd/")}
    h1, h2, gamma, lambda_n, l2, lambda_a, eps, bonus, tau, actor_lr, critic_lr = f["config"]
    cfg = DDPGfDConfig(hidden=[int(h1), int(h2)], gamma=gamma, lambda_n=lambda_n, l2=l2, lambda_a=lambda_a,
                       priority_eps=eps, demo_bonus=bonus, tau=tau, actor_lr=actor_lr,
                       critic_lr=critic_lr)  # fmt: skip
    updates = f["in/obs"].shape[0]
    worst = {"metrics": 0.0, "priority": 0.0, "params": 0.0}
    for u in range(updates):
        nets = Nets(cfg, OBS, ACT, [np.random.default_rng(9) for _ in range(K)])
        for name in ("actor", "critic", "actor_target", "critic_target"):
            opt = getattr(nets, f"{name}_opt", None)
            _load(getattr(nets, name), opt, f, f"start/{name}", f"start/{name}_opt" if opt else None, u)
        batch = Sample(**{field: f[f"in/{field}"][u] for field in Sample._fields})
        info, prio = ddpgfd_update(nets, batch, cfg)
        for key, value in info.items():
            worst["metrics"] = max(worst["metrics"], _rel(value, f[f"out/{key}"][u]))
        worst["priority"] = max(worst["priority"], _rel(prio, f["out/priority"][u]))
        for name in ("actor", "critic", "actor_target", "critic_target"):
            prefix, at = _after(f, f"start/{name}", u, updates)
            worst["params"] = max(worst["params"], _worst(getattr(nets, name), f, prefix, at))
        for name in ("actor", "critic"):  # Adam's step count moved on with the recording's
            prefix, at = _after(f, f"start/{name}_opt", u, updates)
            step = f[f"{prefix}/step"] if at is None else f[f"{prefix}/step"][at]
            opt, net = getattr(nets, f"{name}_opt"), getattr(nets, name)
            assert all(float(opt.state[p]["step"]) == float(step) for p in net.params)
    assert max(worst.values()) < RTOL, worst


def test_pofd_discriminator_steps_equal_the_recording(recorded):
    f = {k[len("pofd/") :]: v for k, v in recorded.items() if k.startswith("pofd/")}
    hidden, lr = f["config"]
    cfg = POfDConfig(disc_hidden=[int(hidden)], disc_lr=float(lr))
    updates = f["in/pol_obs"].shape[0]
    worst = {"metrics": 0.0, "params": 0.0}
    for u in range(updates):
        disc = Discriminator(cfg, OBS, ACT, [np.random.default_rng(9) for _ in range(K)])
        _load(disc.net, disc.opt, f, "start/net", "start/opt", u)
        pol = (f["in/pol_obs"][u], f["in/pol_act"][u])
        demo = (f["in/demo_obs"][u], f["in/demo_act"][u])
        info = disc.step(pol, demo)
        for key, value in info.items():
            worst["metrics"] = max(worst["metrics"], _rel(value, f[f"out/{key}"][u]))
        prefix, at = _after(f, "start/net", u, updates)
        worst["params"] = max(worst["params"], _worst(disc.net, f, prefix, at))
    assert max(worst.values()) < RTOL, worst


def test_a_stacked_mlp_starts_where_the_per_layer_initialisation_did():
    """Each member's weights drawn from its generator layer by layer, (in, out) then bias,
    the last layer at DDPG's bound: the draws a population's per-layer networks made."""
    from lwh.algos.network import StackedMLP

    net = StackedMLP([5, 4, 3], [np.random.default_rng(s) for s in (0, 1)], out="tanh", last_init=3e-3)
    for k, seed in enumerate((0, 1)):
        rng = np.random.default_rng(seed)
        w0 = rng.uniform(-1 / np.sqrt(5), 1 / np.sqrt(5), (5, 4))
        b0 = rng.uniform(-1 / np.sqrt(5), 1 / np.sqrt(5), 4)
        w1 = rng.uniform(-3e-3, 3e-3, (4, 3))
        b1 = rng.uniform(-3e-3, 3e-3, 3)
        state = net.member_state(k)
        np.testing.assert_array_equal(state["0.weight"], w0.T.astype(np.float32))
        np.testing.assert_array_equal(state["0.bias"], b0.astype(np.float32))
        np.testing.assert_array_equal(state["2.weight"], w1.T.astype(np.float32))
        np.testing.assert_array_equal(state["2.bias"], b1.astype(np.float32))
    x = torch.randn(2, 7, 5)
    with torch.no_grad():
        out = net(x)
        assert out.shape == (2, 7, 3) and float(out.abs().max()) < 1.0  # tanh
        torch.testing.assert_close(net(x[1:], member=1), out[1:], rtol=1e-6, atol=1e-7)
