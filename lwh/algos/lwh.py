"""LwH: learning with a non-expert helper (Sec. III-B, Algorithm 1), and A3C as its
no-prior special case.

Reads top to bottom (its config, Table II and the SPEC section 4 switches, is
``lwh_config``): prior schedule (eq. 25), loss and its gradient (eq. 19, released-code
form), the two updates with A3C's optimizer-step count, and the synchronous runner (a
population of K runs); the factory that picks it or the async one (``lwh_async``) is
``lwh_factory.make_runner``. The network is ``actor_critic.ActorCritic``; acting, the
rollout record and GAE are ``onpolicy``'s. Every array carries the members on its first
axis (after time).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import numpy as np
from torch import nn

from lwh.algos.actor_critic import (
    ActorCritic,
    layer_sizes,
    num_params,
    padded_size,
)
from lwh.algos.adam import FlatAdam
from lwh.algos.handwritten import ppo_update, update
from lwh.algos.learner import AutogradLearner, LossFn, batch_dict, check_loss
from lwh.algos.losses import lwh_loss, policy_log_prob
from lwh.algos.lwh_config import LwHConfig, hidden_widths, num_groups
from lwh.algos.network import ActorCriticNet, ParamLayout, initial_rows
from lwh.algos.onpolicy import Collector, Rollout, env_base_seed
from lwh.algos.registry import PopulationBase, check_population, seed_stream
from lwh.engine import namespace, to_numpy
from lwh.engine.memory import member_bytes as estimate_member_bytes
from lwh.engine.ops import contiguous
from lwh.priors import prior_std
from lwh.runs.context import RunContext
from lwh.runs.rollout import BatchPolicy, MemberPolicy


# --------------------------------------------------------------------- prior schedule
def prior_variance_scale(
    cfg: LwHConfig, beta: float | np.ndarray, global_steps: int, num_workers: int
) -> float | np.ndarray:
    """Factor on the prior's variance after ``global_steps`` env steps (eq. 25, released code).

    The prior's variance (or standard deviation, ``decay_target="std"``) is multiplied by
    ``1 + beta * (t - 1)``, t = steps of one worker (T / J) or all steps (T). ``beta`` may
    be an array (one rate per population member); the factor then is too.
    """
    t = global_steps / num_workers if cfg.decay_clock == "worker" else float(global_steps)
    factor = 1.0 + beta * max(t - 1.0, 0.0)
    return factor if cfg.decay_target == "variance" else factor * factor


def decayed_prior_std(cfg: LwHConfig, ctx: RunContext, global_steps: int) -> float:
    """The prior's standard deviation after ``global_steps`` (0 without a prior), as logged."""
    if not cfg.use_prior:
        return 0.0
    scale = prior_variance_scale(cfg, ctx.beta, global_steps, ctx.num_envs)
    return prior_std(ctx.sigma_h, ctx.sigma_is_variance) * math.sqrt(scale)


# -------------------------------------------------------------------------- loss
class Batch(NamedTuple):
    """Samples flattened for the update, (K, B, ...) per member: one worker segment after another."""

    obs: np.ndarray  # (K, B, D)
    actions: np.ndarray  # (K, B, A) unclipped samples
    prior_mu: np.ndarray | None  # (K, B, A)
    prior_var: np.ndarray | None  # (K, B, A)
    advantages: np.ndarray  # (K, B) GAE of pi_b
    returns: np.ndarray  # (K, B) value targets
    old_logp: np.ndarray | None = None  # (K, B) float64 log pi_old(a|s), the collecting policy's (PPO)


def segment_major(rollout: Rollout, cfg: LwHConfig) -> Batch:
    """The rollout as a :class:`Batch` whose env columns (worker segments) are contiguous
    within each member, with targets from the collecting values, as the A3C worker computes
    them (rewards times ``cfg.reward_scale``)."""
    xp = namespace(rollout.rewards)
    if cfg.reward_scale != 1.0:
        scale = np.float32(cfg.reward_scale) if xp is np else float(np.float32(cfg.reward_scale))
        rollout = rollout._replace(rewards=rollout.rewards * scale)
    adv, returns = rollout.targets(cfg.gamma, cfg.gae_lambda)

    def flat(x: np.ndarray | None) -> np.ndarray | None:
        if x is None:
            return None
        x = xp.moveaxis(x, 0, 2)  # (K, J, T, ...)
        return contiguous(xp.reshape(x, (x.shape[0], x.shape[1] * x.shape[2], *x.shape[3:])))

    return Batch(
        flat(rollout.obs), flat(rollout.actions), flat(rollout.prior_mu), flat(rollout.prior_var), flat(adv),
        flat(returns),
    )  # fmt: skip


# -------------------------------------------------------------------------- runner
def network(cfg: LwHConfig, ctx: RunContext) -> ActorCriticNet:
    """The autograd learner's network for this config and task (Fig. 2 by default)."""
    return ActorCriticNet(ctx.obs_dim, ctx.act_dim, hidden_widths(cfg.hidden), cfg.activation, cfg.layer_norm)


def loss_of(cfg: LwHConfig) -> LossFn:
    """One member's loss, ``f(heads, batch, entropy_coef) -> (total, metrics)``:
    :func:`lwh.algos.losses.lwh_loss` with this config's settings."""
    return functools.partial(
        lwh_loss,
        value_coef=cfg.value_coef,
        behaviour=cfg.logprob == "behaviour",
        ppo_clip=cfg.ppo_clip if cfg.policy_loss == "ppo" else None,
    )


class LwHRunner(PopulationBase):
    """Synchronous runner of a population of K runs: each member's J envs in one vector env
    of K x J envs, batched acting, A3C's step count, one fused optimizer step for all.

    Each iteration collects a t_max-step segment from all envs with each member's behaviour
    policy, then takes one Adam step per worker segment (``algo.minibatches`` to group
    them): a member makes T / t_max optimizer steps on T samples, exactly as many as the
    paper's A3C. Members differ only in ``seed``, ``sigma_h`` and ``beta``; member k
    follows the trajectory of its run alone (same tasks, noise, initial weights). K = 1 is
    a single run.
    """

    def __init__(self, cfg: LwHConfig, ctxs: list[RunContext]):
        check_population(ctxs)
        self.cfg, self.ctxs = cfg, list(ctxs)
        ctx = ctxs[0]
        self.num_envs = ctx.num_envs
        self.groups = num_groups(cfg, ctx.num_envs)
        self.engine = ctx.engine
        self.obs_dim, self.act_dim = ctx.obs_dim, ctx.act_dim
        rngs = [seed_stream(c.seed, 0x1417) for c in ctxs]
        #: The autograd learner (``algo.learner=autograd``), else None and ``net``/``opt``
        #: are the hand-derived learner's network and optimizer.
        self.learner: AutogradLearner | None = None
        if cfg.learner == "autograd":
            module = self.make_network()
            rows = initial_rows(module, ParamLayout(module), rngs)
            self.learner = AutogradLearner(
                module, rows, self.make_loss(), cfg.lr, cfg.amsgrad, cfg.max_grad_norm, cfg.compile,
                device=self.engine.device,
            )  # fmt: skip
        else:
            self.net = ActorCritic(ctx.obs_dim, ctx.act_dim, rngs=rngs, engine=self.engine)
            self.opt = FlatAdam(
                self.net.flat, cfg.lr, cfg.amsgrad, cfg.max_grad_norm, size=self.net.num_params
            )
        self.steps = 0
        self.betas = np.array([c.beta for c in ctxs])
        self.entropy_coefs = np.full(len(ctxs), float(cfg.entropy_coef))
        prior = ctx.make_prior() if cfg.use_prior else None
        var0 = [prior_std(c.sigma_h, c.sigma_is_variance) ** 2 if cfg.use_prior else 0.0 for c in ctxs]
        self.collector = Collector(
            ctx,
            ctx.num_envs,
            prior,
            np.array(var0),
            lambda k: prior_variance_scale(cfg, self.betas, self.steps + k, self.num_envs),
            [seed_stream(c.seed, 0xAC7) for c in ctxs],
            [env_base_seed(c.seed) for c in ctxs],
        )

    def make_network(self) -> nn.Module:
        """The autograd learner's network, one member's module (:func:`network`: Fig. 2, or
        the widths and activation of the config): a variant overrides this to change it.
        Reads ``self.cfg`` and ``self.ctxs`` only."""
        return network(self.cfg, self.ctxs[0])

    def make_loss(self) -> LossFn:
        """The autograd learner's loss for one member, ``f(heads, batch, entropy_coef) ->
        (total, metrics)`` (:func:`loss_of` this config): a variant overrides this to change
        the learning rule, and writes no gradient. Reads ``self.cfg`` only."""
        return loss_of(self.cfg)

    @classmethod
    def check_learning_rule(cls, cfg: LwHConfig, ctx: RunContext) -> None:
        """Refuse (ValueError, before anything is written) a network of :meth:`make_network`
        that does not take the task's observation, or a loss of :meth:`make_loss` whose
        total or metrics are not scalars (:func:`lwh.algos.learner.check_loss`)."""
        if cfg.learner != "autograd":
            return
        probe = cls.__new__(cls)  # the two factories read the config and the task only
        probe.cfg, probe.ctxs = cfg, [ctx]
        check_loss(probe.make_network(), probe.make_loss(), ctx.obs_dim, ctx.act_dim)

    @property
    def actor(self) -> Any:
        """What acts: the network whose ``forward(obs)`` gives every member's heads."""
        return self.learner if self.learner is not None else self.net

    @property
    def optimizer(self) -> FlatAdam:
        """The members' Adam (each member's learning rate, its moments)."""
        return self.learner.opt if self.learner is not None else self.opt

    def iterate(self) -> list[dict[str, float]]:
        """Collect one segment from every env, then update. A member whose update left
        non-finite weights reports non-finite losses (the loop then ends it FAILED)."""
        rollout = self.collector.collect(self.actor, self.cfg.t_max)
        self.steps += rollout.rewards.shape[0] * rollout.rewards.shape[2]
        rollout, extra = self.prepare(rollout)
        batch = segment_major(rollout, self.cfg)
        cfg, learner = self.cfg, self.learner
        rngs = [seed_stream(c.seed, 0x990, self.steps) for c in self.ctxs] if cfg.policy_loss == "ppo" else []
        if learner is not None and cfg.policy_loss == "ppo":
            behaviour = cfg.logprob == "behaviour"

            def old_logp(heads: Any, b: dict[str, Any]) -> Any:
                return policy_log_prob(heads, b, behaviour).double().sum(-1)

            info = learner.ppo_update(
                batch_dict(batch, learner.device), self.groups, cfg.ppo_epochs, cfg.ppo_normalize_advantages,
                rngs, self.entropy_coefs, old_logp,
            )  # fmt: skip
        elif learner is not None:
            data = batch_dict(batch, learner.device)
            info = learner.update(data, self.groups, cfg.update, cfg.t_max, self.entropy_coefs)
        elif cfg.policy_loss == "ppo":
            info = ppo_update(self.net, self.opt, batch, cfg, self.groups, rngs, self.entropy_coefs)
        else:
            info = update(self.net, self.opt, batch, cfg, self.groups, self.entropy_coefs)
        info.update(extra)
        finite = learner.finite() if learner is not None else self.net.finite()
        broken = ~finite | self.collector.broken
        out = [{k: float(v[m]) for k, v in info.items()} for m in range(self.members)]
        for m in np.flatnonzero(broken):
            out[m] = {k: math.nan for k in out[m]}
        return out

    def prepare(self, rollout: Rollout) -> tuple[Rollout, dict[str, np.ndarray]]:
        """The rollout the update learns from, and extra ``loss/...`` metrics ((K,) each):
        the rollout as collected here; POfD reshapes its rewards."""
        return rollout, {}

    def remove(self, members: list[int]) -> None:
        """Go on without ``members`` (indices into the current members)."""
        keep = [m for m in range(self.members) if m not in set(members)]
        if self.learner is not None:
            self.learner.keep(keep)
        else:
            states = [self.opt.state_dict(m) for m in keep]
            lrs = [self.opt.lrs[m] for m in keep]
            rows = keep if self.engine.is_numpy else self.engine.asarray(np.asarray(keep, dtype=np.int64))
            self.net = ActorCritic(self.net.obs_dim, self.net.act_dim, flat=contiguous(self.net.flat[rows]))
            self.opt = FlatAdam(
                self.net.flat, self.cfg.lr, self.cfg.amsgrad, self.cfg.max_grad_norm, size=self.net.num_params
            )
            for m, (state, lr) in enumerate(zip(states, lrs, strict=True)):
                self.opt.load_state_dict(state, m)
                self.opt.set_lr(m, lr)
        self.collector.keep(keep)
        self.ctxs = [self.ctxs[m] for m in keep]
        self.betas = self.betas[keep]
        self.entropy_coefs = self.entropy_coefs[keep]

    def log_metrics(self) -> list[dict[str, float]]:
        """Each member's episodes finished since the last call, and its prior's spread."""
        return [
            {
                **window.drain(),
                "train/prior_std": decayed_prior_std(self.cfg, ctx, self.steps),
            }
            for window, ctx in zip(self.collector.windows, self.ctxs, strict=True)
        ]

    def eval_policy(self, k: int = 0) -> BatchPolicy:
        """Member k's learned policy: its mean action (all members' in one call where the
        evaluation takes every member at once)."""
        return MemberPolicy(self._mean_actions, k, self.members)

    def _mean_actions(self, obs: np.ndarray) -> np.ndarray:
        """Every member's mean action on its observations (K, n, D), host arrays."""
        if self.learner is not None:
            obs = obs if self.engine.is_numpy else self.engine.asarray(obs, self.engine.xp.float32)
            return to_numpy(self.learner.forward(obs, each=True).mu)
        if self.engine.is_numpy:
            return self.net.forward(obs).mu
        return to_numpy(self.net.forward(self.engine.asarray(obs, self.engine.xp.float32)).mu)

    def member_settings(self, k: int) -> dict[str, float]:
        """Member k's settings that population-based training copies and perturbs
        (:data:`lwh.config.PBT_SETTINGS`)."""
        return {
            "sigma_h": float(self.ctxs[k].sigma_h),
            "beta": float(self.betas[k]),
            "lr": self.optimizer.lrs[k],
            "entropy_coef": float(self.entropy_coefs[k]),
        }

    def set_member_settings(
        self,
        k: int,
        sigma_h: float | None = None,
        beta: float | None = None,
        lr: float | None = None,
        entropy_coef: float | None = None,
    ) -> None:
        """Give member k another ``sigma_h`` (its prior's spread before decay), ``beta`` (its
        decay rate), ``lr`` (its Adam step) or ``entropy_coef`` from now on."""
        if lr is not None:
            self.optimizer.set_lr(k, lr)
        if entropy_coef is not None:
            if not entropy_coef >= 0:
                raise ValueError(f"entropy_coef={entropy_coef!r} must be >= 0")
            self.entropy_coefs[k] = float(entropy_coef)
        ctx = self.ctxs[k]
        if sigma_h is not None:
            ctx = dataclasses.replace(ctx, sigma_h=float(sigma_h))
            if self.cfg.use_prior:
                self.collector.prior_var[k] = prior_std(ctx.sigma_h, ctx.sigma_is_variance) ** 2
        if beta is not None:
            ctx = dataclasses.replace(ctx, beta=float(beta))
            self.betas[k] = float(beta)
        self.ctxs[k] = ctx

    def copy_member(self, src: int, dst: int) -> None:
        """Member ``dst`` takes member ``src``'s weights and optimizer state (its envs, noise
        and settings stay its own)."""
        if self.learner is not None:
            self.learner.copy_member(src, dst)
            return
        self.net.load_state_dict(self.net.state_dict(src), dst)
        self.opt.load_state_dict(self.opt.state_dict(src), dst)

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Member k's network, optimizer, collector (envs, noise, prior, episodes), step
        count and settings: exactly a single run's state."""
        if self.learner is not None:
            net, optimizer = self.learner.member_state(k)
        else:
            net, optimizer = self.net.state_dict(k), self.opt.state_dict(k)
        return {
            "net": net,
            "optimizer": optimizer,
            "collector": self.collector.state_dict(k),
            "global_steps": self.steps,
            "settings": self.member_settings(k),
        }

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member from its :meth:`state_dict` exactly (all at the same step)."""
        if len(states) != self.members:
            raise ValueError(f"got {len(states)} member states for {self.members} members")
        steps = {int(s["global_steps"]) for s in states}
        if len(steps) > 1:
            raise ValueError(f"members of a population must resume at one step, got {sorted(steps)}")
        for m, state in enumerate(states):
            if self.learner is not None:
                self.learner.load_member(m, state["net"], state["optimizer"])
                continue
            if "flat" not in state["net"]:
                raise ValueError(
                    "this checkpoint was written by the autograd learner; resume it with "
                    "algo.learner=autograd (the learner that wrote it) or train anew"
                )
            self.net.load_state_dict(state["net"], m)
            self.opt.load_state_dict(state["optimizer"], m)
        self.collector.load_state_dict([s["collector"] for s in states])
        for m, state in enumerate(states):  # PBT may have changed them (older checkpoints lack them)
            if "settings" in state:
                self.set_member_settings(m, **state["settings"])
        self.steps = steps.pop()

    def close(self) -> None:
        """Close the envs (idempotent; the state stays readable)."""
        self.collector.env.close()


def member_bytes(cfg: LwHConfig, ctx: RunContext) -> int:
    """Estimated device memory of one member of the sync runner (``lwh.engine.memory``)."""
    sizes = layer_sizes(ctx.obs_dim, ctx.act_dim)
    groups = num_groups(cfg, ctx.num_envs) if cfg.update == "a3c" else 1
    params = ctx.params
    cells = 1 if params is None else (2 * params.block_half) ** 2
    rays = 0 if params is None else params.ray_angles.size
    return estimate_member_bytes(
        sizes, padded_size(num_params(sizes)), ctx.num_envs, cfg.t_max, groups, cells, rays
    )


def shareable(cfg: LwHConfig) -> bool:
    """Whether runs of this config can train as one population (the sync runner)."""
    return cfg.runner == "sync"


def supports_pbt(cfg: LwHConfig) -> bool:
    """Whether runs of this config take part in PBT: the sync runner copies a member's
    weights, Adam moments and per-member settings (σ_h, β, lr, entropy coefficient)."""
    return cfg.runner == "sync"
