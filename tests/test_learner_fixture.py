"""The autograd learner against the recorded hand-derived one (``tests/fixtures``): started
from each recorded update's state on its recorded inputs, its gradients, losses and the
resulting parameters and Adam moments equal the record within 1e-5 relative."""

from __future__ import annotations

import functools
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from lwh.algos.learner import AutogradLearner, batch_dict
from lwh.algos.losses import lwh_loss, policy_log_prob
from lwh.algos.lwh_config import LwHConfig
from lwh.algos.network import ActorCriticNet, ParamLayout

FIXTURE = Path(__file__).parent / "fixtures" / "learner_updates.npz"
OBS_DIM, ACT_DIM = 22, 2
CASES = {
    "sequential_prior_clip": {"update": "sequential", "max_grad_norm": 0.5},
    "a3c_prior": {"update": "a3c"},
    "sequential_none": {"update": "sequential", "use_prior": False},
    "a3c_none": {"update": "a3c", "use_prior": False},
    "ppo_prior": {"policy_loss": "ppo", "ppo_epochs": 2, "minibatches": 2},
}
RTOL = 1e-5


@functools.cache
def _fixture() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as f:
        return {k: f[k] for k in f.files}


def _handwritten_to_module(old: np.ndarray, hidden: tuple[int, ...], layout: ParamLayout) -> np.ndarray:
    """Rows in the hand-derived learner's layout (each layer's W as (in, out), then b) as
    rows of the module's (``nn.Linear``'s weight as (out, in))."""
    sizes = [OBS_DIM, *hidden, 1 + 2 * ACT_DIM]
    new = np.zeros((*old.shape[:-1], layout.width), dtype=old.dtype)
    names = [f"trunk.{2 * i}" for i in range(len(hidden))] + ["head"]
    offset = 0
    for name, (n_in, n_out) in zip(names, itertools.pairwise(sizes), strict=True):
        W = old[..., offset : offset + n_in * n_out].reshape(*old.shape[:-1], n_in, n_out)
        b = old[..., offset + n_in * n_out : offset + n_in * n_out + n_out]
        offset += n_in * n_out + n_out
        i = layout.names.index(f"{name}.weight")
        o = layout.offsets[i]
        new[..., o : o + n_in * n_out] = np.swapaxes(W, -1, -2).reshape(*old.shape[:-1], -1)
        o = layout.offsets[layout.names.index(f"{name}.bias")]
        new[..., o : o + n_out] = b
    assert offset == old.shape[-1]
    return new


def _rel(new: np.ndarray, old: np.ndarray) -> float:
    """The largest difference relative to the largest magnitude, per member (last axes)."""
    new, old = np.asarray(new, np.float64), np.asarray(old, np.float64)
    axes = tuple(range(1, old.ndim)) if old.ndim > 1 else None
    scale = np.maximum(np.abs(old).max(axis=axes), 1e-30)
    return float((np.abs(new - old).max(axis=axes) / scale).max())


class _Orders:
    """Replays recorded permutations."""

    def __init__(self, orders: np.ndarray):
        self.orders = list(orders)

    def permutation(self, n: int) -> np.ndarray:
        order = np.asarray(self.orders.pop(0), dtype=np.int64)
        assert order.shape == (n,)
        return order


@pytest.mark.parametrize("case", list(CASES))
def test_the_autograd_learner_equals_the_recorded_hand_derived_one(case):
    f = _fixture()
    hidden = tuple(int(h) for h in f["hidden"])
    lrs, entropy = f["lrs"], f["entropy"]
    cfg = LwHConfig(lr=float(lrs[0]), t_max=4, **CASES[case])
    net = ActorCriticNet(OBS_DIM, ACT_DIM, hidden)
    layout = ParamLayout(net)
    conv = functools.partial(_handwritten_to_module, hidden=hidden, layout=layout)
    p = f"{case}/"
    updates = f[p + "start_flat"].shape[0]
    fields = ("obs", "actions", "prior_mu", "prior_var", "advantages", "returns")
    behaviour = cfg.logprob == "behaviour"
    loss = functools.partial(
        lwh_loss,
        value_coef=cfg.value_coef,
        behaviour=behaviour,
        ppo_clip=cfg.ppo_clip if cfg.policy_loss == "ppo" else None,
    )
    worst = dict.fromkeys(("grads", "losses", "params", "moments"), 0.0)
    for u in range(updates):
        start = conv(f[p + "start_flat"][u])
        learner = AutogradLearner(net, start, loss, cfg.lr, cfg.amsgrad, cfg.max_grad_norm)
        for k, lr in enumerate(lrs):
            learner.set_lr(k, float(lr))
        state = learner.opt.state
        state["step"].fill_(float(f[p + "start_step"][u]))
        for key in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq"):
            state[key].copy_(torch.from_numpy(conv(f[p + f"start_{key}"][u])))
        seen: list[np.ndarray] = []
        learner.on_grads = lambda grad, seen=seen: seen.append(grad.detach().numpy().copy())
        batch = batch_dict(tuple(f.get(p + f"in_{x}", [None] * updates)[u] for x in fields))
        if cfg.policy_loss == "ppo":
            orders = f[p + "orders"][u]  # (epochs, K, n)
            rngs = [_Orders(orders[:, k]) for k in range(2)]

            def old_logp(heads, b):
                return policy_log_prob(heads, b, behaviour).double().sum(-1)

            info = learner.ppo_update(
                batch, 2, cfg.ppo_epochs, cfg.ppo_normalize_advantages, rngs, entropy, old_logp
            )
        else:
            info = learner.update(batch, 2, cfg.update, cfg.t_max, entropy)
        worst["grads"] = max(worst["grads"], _rel(np.stack(seen), conv(f[p + "grads"][u])))
        for key, value in info.items():
            recorded = f[p + f"info_{key}"][u]
            scale = np.maximum(np.abs(recorded), 1e-12)  # a clip fraction may be 0
            worst["losses"] = max(worst["losses"], float(np.max(np.abs(value - recorded) / scale)))
        last = u + 1 == updates

        def after(key: str, u: int = u, last: bool = last) -> np.ndarray:
            return f[p + f"end_{key}"] if last else f[p + f"start_{key}"][u + 1]

        worst["params"] = max(worst["params"], _rel(learner.flat.numpy(), conv(after("flat"))))
        for key in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq"):
            worst["moments"] = max(worst["moments"], _rel(state[key].numpy(), conv(after(key))))
        assert float(state["step"]) == float(after("step"))
    assert max(worst.values()) < RTOL, worst
