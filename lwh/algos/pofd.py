"""POfD: policy optimization from demonstrations (Kang, Jie and Feng, ICML 2018; the paper's
eq. 16-17; SPEC section 5), on the same actor-critic learner as LwH and A3C.

A discriminator D_nu(s, a) is trained by ascending ``E_pi[log D] + E_E[log(1 - D)]`` (D -> 1
on the policy's pairs, D -> 0 on the demonstrations'); the rollout's rewards are then
reshaped, ``r' = r - lambda_1 log(D(s, a) + 1e-8)``, after the discriminator's update on the
same batch, and returns, advantages and value targets all use r'. The policy is the A3C
learner without a prior (pi_b = pi_theta), with its entropy bonus as POfD's lambda_2 and A3C's
optimizer-step count, so POfD gets the same update and populations as LwH.

The discriminator sees actions as the env executes them (clipped to [-1, 1]), as the
demonstrations store them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from lwh.algos.demo_source import check_digest, load_run_demos
from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.algos.lwh_config import check as lwh_check
from lwh.algos.network import StackedMLP, adam_load_member, adam_member_state
from lwh.algos.onpolicy import Rollout
from lwh.algos.registry import Runner, seed_stream
from lwh.runs.context import RunContext

LOG_FLOOR = 1e-8  # log(D + 1e-8): the bound on the reshaped reward (SPEC section 5)


@dataclass
class POfDConfig(LwHConfig):
    """POfD's settings on top of the learner's (every LwHConfig key applies: lr, t_max, ...).

    Attributes:
        lambda_1: weight of the occupancy-measure term, the reward bonus
            ``-lambda_1 log D`` [Kang et al.: tuned per task; here 1e-3: the bonus's
            discounted value, ``lambda_1 E[-log D] / (1 - gamma)``, stays well below the
            success reward of 1, as SPEC section 5 warns].
        entropy_coef: lambda_2, the entropy bonus [here 0.01, LwH's].
        demo_transitions: demonstration transitions from the prior [SPEC: 1e6].
        disc_hidden: the discriminator's hidden widths [here 64-64, tanh-free ReLU MLP].
        disc_lr: its Adam step size [here 1e-4].
        disc_updates: discriminator steps per rollout, each on the rollout's policy pairs
            and as many demonstration pairs drawn uniformly from all demonstrations [here 1].
        disc_start: env steps (per run) before the rewards are reshaped; the discriminator
            trains from the start [here 0].
    """

    name: str = "pofd"
    use_prior: bool = False
    lambda_1: float = 1e-3
    demo_transitions: int = 1_000_000
    disc_hidden: list[int] = field(default_factory=lambda: [64, 64])
    disc_lr: float = 1e-4
    disc_updates: int = 1
    disc_start: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        for key, low in {"lambda_1": 0.0, "demo_transitions": 1, "disc_updates": 0, "disc_start": 0}.items():
            if getattr(self, key) < low:
                raise ValueError(f"algo.{key}={getattr(self, key)!r} must be >= {low}")
        if not self.disc_lr > 0:
            raise ValueError(f"algo.disc_lr={self.disc_lr!r} must be > 0")
        if not self.disc_hidden or min(self.disc_hidden) < 1:
            raise ValueError(
                f"algo.disc_hidden={list(self.disc_hidden)!r} must be a non-empty list of widths >= 1"
            )


def check(cfg: POfDConfig, ctx: RunContext) -> None:
    """Settings that cannot work together (raised before anything is written)."""
    if ctx.prior == "none":
        raise ValueError(
            "algo=pofd learns from demonstrations and prior=none gives none; set prior=senavo or "
            "prior=naive (the demonstrator)"
        )
    if cfg.use_prior:
        raise ValueError("algo=pofd acts with its own policy; algo.use_prior=true is LwH (algo=lwh)")
    if cfg.runner != "sync":
        raise ValueError("algo=pofd runs on the sync runner; drop algo.runner=async")
    if not ctx.sigma_h > 0:
        raise ValueError(f"sigma_h={ctx.sigma_h!r} must be > 0")
    lwh_check(cfg, dataclasses.replace(ctx, prior="none"))  # the learner's own rules


class Discriminator:
    """D_nu(s, a) of K members, a sigmoid MLP on (observation, clipped action)."""

    def __init__(self, cfg: POfDConfig, obs_dim: int, act_dim: int, rngs: list[np.random.Generator]):
        self.net = StackedMLP([obs_dim + act_dim, *cfg.disc_hidden, 1], rngs)  # logits
        self.opt = torch.optim.Adam(self.net.params, lr=cfg.disc_lr, fused=True)

    def logits(self, obs: np.ndarray, action: np.ndarray) -> torch.Tensor:
        """(K, B) logits of D for (K, B, ...) pairs."""
        x = np.concatenate([obs, np.clip(action, -1.0, 1.0)], axis=-1).astype(np.float32, copy=False)
        return self.net(torch.from_numpy(np.ascontiguousarray(x)))[..., 0]

    def step(
        self, pol: tuple[np.ndarray, np.ndarray], demo: tuple[np.ndarray, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """One ascent step on ``E_pi[log D] + E_E[log(1 - D)]`` (the binary cross-entropy of
        label 1 on policy pairs and 0 on demonstration pairs, descended); per-member means."""
        lp, ld = self.logits(*pol), self.logits(*demo)
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        loss = bce(lp, torch.ones_like(lp), reduction="none").mean(1)
        loss = loss + bce(ld, torch.zeros_like(ld), reduction="none").mean(1)
        self.opt.zero_grad(set_to_none=False)
        loss.sum().backward()
        self.opt.step()
        with torch.no_grad():
            return {
                "loss/discriminator": loss.detach().double().numpy(),
                "train/d_policy": torch.sigmoid(lp).mean(1).double().numpy(),
                "train/d_demo": torch.sigmoid(ld).mean(1).double().numpy(),
            }

    def prob(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """D(s, a), (K, B)."""
        with torch.no_grad():
            return torch.sigmoid(self.logits(obs, action)).numpy()


def reshape_rewards(rollout: Rollout, d: np.ndarray, lambda_1: float) -> Rollout:
    """``r' = r - lambda_1 log(D + 1e-8)`` on every step of the rollout (D: (T, K, J))."""
    bonus = (-lambda_1 * np.log(d.astype(np.float64) + LOG_FLOOR)).astype(np.float32)
    return rollout._replace(rewards=rollout.rewards + bonus)


class POfDRunner(LwHRunner):
    """The synchronous A3C learner of a population, with a discriminator per member and
    the reshaped rewards (see the module docstring)."""

    def __init__(self, cfg: POfDConfig, ctxs: list[RunContext]):
        super().__init__(cfg, ctxs)
        self.demos = load_run_demos(ctxs, cfg.demo_transitions)
        ctx = ctxs[0]
        self.disc = Discriminator(cfg, ctx.obs_dim, ctx.act_dim, [seed_stream(c.seed, 0xD15C) for c in ctxs])
        self.demo_rngs = [seed_stream(c.seed, 0xDE5A) for c in ctxs]
        self._last: dict[str, np.ndarray] = {}
        self._bonus = np.zeros(len(ctxs))

    def prepare(self, rollout: Rollout) -> tuple[Rollout, dict[str, np.ndarray]]:
        """Update D on the rollout's pairs (against as many demonstration pairs), then
        reshape the rollout's rewards with the updated D."""
        cfg: POfDConfig = self.cfg  # type: ignore[assignment]
        T, K, J = rollout.rewards.shape
        obs = np.moveaxis(rollout.obs, 1, 0).reshape(K, T * J, -1)
        act = np.moveaxis(rollout.actions, 1, 0).reshape(K, T * J, -1)
        disc_info: dict[str, np.ndarray] = {}
        for _ in range(cfg.disc_updates):
            disc_info = self.disc.step((obs, act), self._demo_batch(T * J))
        self._last = {k: v for k, v in disc_info.items() if k.startswith("train/")}
        if self.steps > cfg.disc_start and cfg.lambda_1 > 0:
            d = self.disc.prob(obs, act).reshape(K, T, J).transpose(1, 0, 2)
            shaped = reshape_rewards(rollout, d, cfg.lambda_1)
            self._bonus = (shaped.rewards - rollout.rewards).mean(axis=(0, 2)).astype(np.float64)
            rollout = shaped
        return rollout, {k: v for k, v in disc_info.items() if k.startswith("loss/")}

    def _demo_batch(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n demonstration pairs per member, uniformly from all of its demonstrations."""
        idx = [
            rng.integers(0, d.arrays["reward"].shape[0], n)
            for rng, d in zip(self.demo_rngs, self.demos, strict=True)
        ]
        obs = np.stack([d.arrays["obs"][i] for d, i in zip(self.demos, idx, strict=True)])
        act = np.stack([d.arrays["action"][i] for d, i in zip(self.demos, idx, strict=True)])
        return obs, act

    def remove(self, members: list[int]) -> None:
        """Go on without ``members``; the others keep their state exactly."""
        keep = [m for m in range(self.members) if m not in set(members)]
        disc = [self._disc_state(m) for m in keep]
        super().remove(members)
        self.demos = [self.demos[m] for m in keep]
        self.demo_rngs = [self.demo_rngs[m] for m in keep]
        self._bonus = self._bonus[keep]
        self._last = {k: v[keep] for k, v in self._last.items()}
        self.disc = Discriminator(
            self.cfg, self.obs_dim, self.act_dim, [np.random.default_rng(0) for _ in keep]
        )  # type: ignore[arg-type]
        for m, state in enumerate(disc):
            self._load_disc(state, m)

    def log_metrics(self) -> list[dict[str, float]]:
        """The learner's metrics, D's means on the last batch and the mean reward bonus."""
        out = super().log_metrics()
        for m, metrics in enumerate(out):
            metrics.update({k: float(v[m]) for k, v in self._last.items()})
            metrics["train/reward_bonus"] = float(self._bonus[m])
        return out

    def datasets(self, k: int) -> list[dict[str, Any]]:
        """Member k's demonstration set (an MLflow input dataset)."""
        return [self.demos[k].dataset()]

    def _disc_state(self, k: int) -> dict[str, Any]:
        return {
            "net": self.disc.net.member_state(k),
            "opt": adam_member_state(self.disc.opt, self.disc.net, k),
            "demo_rng": self.demo_rngs[k].bit_generator.state,
            "demo_digest": self.demos[k].digest,
        }

    def _load_disc(self, state: dict[str, Any], k: int) -> None:
        check_digest(state["demo_digest"], self.demos[k])
        self.disc.net.load_member(state["net"], k)
        adam_load_member(self.disc.opt, self.disc.net, state["opt"], k)
        self.demo_rngs[k].bit_generator.state = state["demo_rng"]

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """The learner's state and member k's discriminator."""
        return {**super().state_dict(k), "discriminator": self._disc_state(k)}

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member exactly."""
        super().load_state_dict(states)
        for k, state in enumerate(states):
            self._load_disc(state["discriminator"], k)


def make_runner(cfg: POfDConfig, ctxs: list[RunContext]) -> Runner:
    """The population runner."""
    return POfDRunner(cfg, ctxs)


#: Its learning rule checked before anything is written (``lwh.config.validate``).
make_runner.check_learning_rule = POfDRunner.check_learning_rule  # type: ignore[attr-defined]
