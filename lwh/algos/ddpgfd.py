"""DDPGfD (Vecerik et al. 2017; the paper's eq. 12-15; SPEC section 5), and plain DDPG as
its no-demonstration case.

DDPG (Lillicrap et al. 2016: actor mu_theta, critic Q_omega, Polyak-averaged target nets,
Gaussian or Ornstein-Uhlenbeck exploration noise) with the prior's demonstrations in the
replay memory for good; prioritized replay whose priority is
``delta^2 + lambda_a ||grad_a Q||^2 + eps`` plus ``eps_D`` on demonstrations; a critic loss
of the 1-step and n-step targets on the same sampled transitions (``L_1 + lambda_n L_n``),
L2 regularisation, several updates per env step or fewer (``updates_per_step``), optional
pre-training on the demonstrations. No behaviour-cloning loss (the paper's eq. 12-15 have
none). Truncations bootstrap from the episode's final observation; true terminals never do.

A population of K runs (members differ in seed, sigma_h and beta) keeps K networks in
:class:`~lwh.algos.network.StackedMLP` rows, K replay memories on a leading axis and
one vector env of K x J envs: each update is one batched pass for all members.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from lwh.algos.ddpgfd_config import DDPGfDConfig
from lwh.algos.demo_source import check_digest, load_run_demos
from lwh.algos.network import StackedMLP, adam_load_member, adam_member_state
from lwh.algos.onpolicy import EpisodeWindow, env_base_seed, env_rows, load_env_rows
from lwh.algos.registry import PopulationBase, Runner, check_population, seed_stream
from lwh.algos.replay import PrioritizedReplay, Sample
from lwh.runs.context import RunContext
from lwh.runs.rollout import BatchPolicy


# -------------------------------------------------------------------------- update
class Nets:
    """Actor, critic, their targets and optimizers, for K members."""

    def __init__(self, cfg: DDPGfDConfig, obs_dim: int, act_dim: int, rngs: list[np.random.Generator]):
        self.cfg = cfg
        self.actor = StackedMLP([obs_dim, *cfg.hidden, act_dim], rngs, out="tanh", last_init=3e-3)
        self.critic = StackedMLP([obs_dim + act_dim, *cfg.hidden, 1], rngs, last_init=3e-3)
        self.actor_target, self.critic_target = self.actor.copy(), self.critic.copy()
        self.actor_opt = torch.optim.Adam(self.actor.params, lr=cfg.actor_lr, weight_decay=cfg.l2, fused=True)
        self.critic_opt = torch.optim.Adam(
            self.critic.params, lr=cfg.critic_lr, weight_decay=cfg.l2, fused=True
        )

    def q(self, critic: StackedMLP, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q(s, a), (K, B)."""
        return critic(torch.cat([obs, action], dim=-1))[..., 0]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The actors' actions for (K, B, obs_dim) observations."""
        with torch.no_grad():
            return self.actor(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))).numpy()

    def state_dict(self, k: int) -> dict[str, Any]:
        """Member k's weights, targets and optimizer moments."""
        return {
            "actor": self.actor.member_state(k),
            "critic": self.critic.member_state(k),
            "actor_target": self.actor_target.member_state(k),
            "critic_target": self.critic_target.member_state(k),
            "actor_opt": adam_member_state(self.actor_opt, self.actor, k),
            "critic_opt": adam_member_state(self.critic_opt, self.critic, k),
        }

    def load_state_dict(self, state: dict[str, Any], k: int) -> None:
        """Load :meth:`state_dict` into member k."""
        for key in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, key).load_member(state[key], k)
        adam_load_member(self.actor_opt, self.actor, state["actor_opt"], k)
        adam_load_member(self.critic_opt, self.critic, state["critic_opt"], k)


def ddpgfd_update(nets: Nets, batch: Sample, cfg: DDPGfDConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One update of every member on its batch: critic (1-step + lambda_n n-step, importance
    weighted), then actor (-Q(s, mu(s)) on the same states), then the targets.

    Returns:
        The ``loss/...`` metrics, (K,) each, and the new priorities (before the exponent),
        (K, B): ``delta^2 + lambda_a ||grad_a Q(s, mu(s))||^2 + eps (+ eps_D for demos)``.
    """
    t = {f: torch.from_numpy(np.ascontiguousarray(getattr(batch, f))) for f in batch._fields if f != "index"}
    obs, action, B = t["obs"], t["action"], batch.obs.shape[1]
    with torch.no_grad():
        # The 1-step and n-step bootstraps in one pass of the targets.
        boot_obs = torch.cat([t["next_obs"], t["nstep_obs"]], dim=1)
        boot = nets.q(nets.critic_target, boot_obs, nets.actor_target(boot_obs))
        y1 = t["reward"] + cfg.gamma * (~t["terminated"]).float() * boot[:, :B]
        yn = t["nstep_return"] + t["nstep_discount"] * boot[:, B:]
    q = nets.q(nets.critic, obs, action)
    err1, errn = y1 - q, yn - q
    w = t["weight"]
    loss_1 = (w * err1 * err1).mean(dim=1)
    loss_n = (w * errn * errn).mean(dim=1)
    nets.critic_opt.zero_grad(set_to_none=False)
    (loss_1 + cfg.lambda_n * loss_n).sum().backward()
    nets.critic_opt.step()

    mu = nets.actor(obs)
    q_pi = nets.q(nets.critic, obs, mu)
    actor_loss = -q_pi.mean(dim=1)
    grads = torch.autograd.grad(actor_loss.sum(), [*nets.actor.params, mu])
    for p, g in zip(nets.actor.params, grads[:-1], strict=True):
        # In the parameter's own layout: autograd returns a weight's gradient transposed
        # (the forward multiplies by W.T), and the fused Adam kernel reads memory as laid out.
        p.grad = g.contiguous()
    nets.actor_opt.step()
    with torch.no_grad():
        grad_a = grads[-1] * -B  # d Q(s, mu(s)) / d a, per sample
        for target, online in ((nets.actor_target, nets.actor), (nets.critic_target, nets.critic)):
            torch._foreach_lerp_(target.params, [p.detach() for p in online.params], cfg.tau)
        delta = err1.detach()
        prio = delta * delta + cfg.lambda_a * (grad_a * grad_a).sum(-1) + cfg.priority_eps
        prio = prio.double().numpy() + cfg.demo_bonus * batch.demo
    info = {
        "loss/critic_1step": loss_1.detach().double().numpy(),
        "loss/critic_nstep": loss_n.detach().double().numpy(),
        "loss/actor": actor_loss.detach().double().numpy(),
        "loss/q": q.detach().mean(dim=1).double().numpy(),
        "loss/demo_share": batch.demo.mean(axis=1).astype(np.float64),
    }
    return info, prio


# -------------------------------------------------------------------------- runner
class DDPGfDRunner(PopulationBase):
    """A population of K DDPGfD (or DDPG) runs: one vector env of K x J envs, K replay
    memories, one batched update for all members.

    Each vector step adds J transitions per member and earns ``J * updates_per_step``
    updates (the fractional part carries over). Member k follows the trajectory of its run
    alone: its own env seeds, noise, sampling generator, demonstrations and initial weights.
    """

    def __init__(self, cfg: DDPGfDConfig, ctxs: list[RunContext]):
        check_population(ctxs)
        self.cfg, self.ctxs = cfg, list(ctxs)
        ctx = ctxs[0]
        self.J, self.obs_dim, self.act_dim = ctx.num_envs, ctx.obs_dim, ctx.act_dim
        self.demos = load_run_demos(ctxs, cfg.demo_transitions) if cfg.use_demos else []
        stride = self.demos[0].spec.num_envs if self.demos else 1
        self.memory = PrioritizedReplay(
            len(ctxs), self.obs_dim, self.act_dim, cfg.buffer_size, self.J,
            [d.arrays for d in self.demos] or None, stride, cfg.per_alpha,
        )  # fmt: skip
        self.nets = Nets(cfg, self.obs_dim, self.act_dim, [seed_stream(c.seed, 0xDD9) for c in ctxs])
        self.noise_rngs = [seed_stream(c.seed, 0xAC7) for c in ctxs]
        self.sample_rngs = [seed_stream(c.seed, 0x5A3) for c in ctxs]
        self.env = self._make_env(len(ctxs))
        seeds = [env_base_seed(c.seed) + i for c in ctxs for i in range(self.J)]
        self.obs, _ = self.env.reset(seed=seeds)
        self.ou = np.zeros((len(ctxs), self.J, self.act_dim), np.float32)
        self.windows = [EpisodeWindow(self.J) for _ in ctxs]
        self.steps = 0
        self.updates = 0
        self.credit = 0.0
        self.pretrained = cfg.pretrain_updates == 0
        self.broken = np.zeros(len(ctxs), dtype=bool)

    def _make_env(self, members: int) -> Any:
        return self.ctxs[0].make_env(members * self.J)

    def _beta(self) -> float:
        cfg = self.cfg
        if cfg.per_beta == 0:
            return 0.0
        return min(1.0, cfg.per_beta + (1.0 - cfg.per_beta) * self.steps / cfg.per_beta_steps)

    def _update(self) -> dict[str, np.ndarray]:
        cfg = self.cfg
        batch = self.memory.sample(cfg.batch_size, self.sample_rngs, cfg.n_step, cfg.gamma, self._beta())
        info, prio = ddpgfd_update(self.nets, batch, cfg)
        finite = np.isfinite(prio).all(axis=1) & np.isfinite(info["loss/actor"])
        prio = np.where(finite[:, None], prio, 1.0)  # a broken member must not break the tree
        self.memory.update_priorities(batch.index, prio)
        self.broken |= ~finite
        self.updates += 1
        return info

    def _explore(self, obs: np.ndarray) -> np.ndarray:
        J, A = self.J, self.act_dim
        if self.steps < self.cfg.learning_starts:
            return np.stack([rng.uniform(-1.0, 1.0, (J, A)).astype(np.float32) for rng in self.noise_rngs])
        action = self.nets.act(obs)
        noise = np.stack([rng.standard_normal((J, A), dtype=np.float32) for rng in self.noise_rngs])
        if self.cfg.noise == "ou":
            # dx = theta (0 - x) + sigma dW: a mean-reverting walk per env (dt = 1).
            self.ou += -self.cfg.ou_theta * self.ou + self.cfg.noise_std * noise
            noise = self.ou
        else:
            noise = self.cfg.noise_std * noise
        action = action + noise
        bad = ~np.isfinite(action).all(axis=(1, 2))
        if bad.any():
            self.broken |= bad
            action[bad] = 0.0
        return np.clip(action, -1.0, 1.0)

    def iterate(self) -> list[dict[str, float]]:
        """One step of every env, then the updates it earned."""
        cfg, K, J = self.cfg, self.members, self.J
        infos: list[dict[str, np.ndarray]] = []
        if not self.pretrained:
            for _ in range(cfg.pretrain_updates):
                infos.append(self._update())
            self.pretrained = True
        obs = self.obs.reshape(K, J, self.obs_dim)
        action = self._explore(obs)
        self.obs, reward, terminated, truncated, info = self.env.step(action.reshape(K * J, self.act_dim))
        done = terminated | truncated
        nxt = self.obs.copy()
        if done.any():
            nxt[done] = info["final_obs"][done]
            if cfg.noise == "ou":
                self.ou.reshape(K * J, -1)[done] = 0.0
        self.memory.add(
            obs, action, reward.reshape(K, J), nxt.reshape(K, J, self.obs_dim),
            terminated.reshape(K, J), done.reshape(K, J),
        )  # fmt: skip
        for k, window in enumerate(self.windows):
            rows = slice(k * J, (k + 1) * J)
            window.add(reward[rows], done[rows], info["success"][rows])
        self.steps += J
        if self.steps > cfg.learning_starts:
            self.credit += J * cfg.updates_per_step
            while self.credit >= 1.0:
                self.credit -= 1.0
                infos.append(self._update())
        if not infos:
            out: list[dict[str, float]] = [{} for _ in range(K)]
        else:
            out = [{key: float(np.mean([i[key][m] for i in infos])) for key in infos[0]} for m in range(K)]
        # Non-finite weights show as non-finite losses or priorities (both set ``broken``).
        for m in np.flatnonzero(self.broken):
            out[m] = {"loss/critic_1step": math.nan}
        return out

    def remove(self, members: list[int]) -> None:
        """Go on without ``members``; the others keep their state exactly."""
        keep = [m for m in range(self.members) if m not in set(members)]
        states = [self.state_dict(m) for m in keep]
        self.ctxs = [self.ctxs[m] for m in keep]
        self.demos = [self.demos[m] for m in keep] if self.demos else []
        self.memory.keep(keep)
        self.nets = Nets(self.cfg, self.obs_dim, self.act_dim, [np.random.default_rng(0) for _ in keep])
        self.noise_rngs = [self.noise_rngs[m] for m in keep]
        self.sample_rngs = [self.sample_rngs[m] for m in keep]
        self.env.close()
        self.env = self._make_env(len(keep))
        self.env.reset(seed=0)  # overwritten below
        self.windows = [EpisodeWindow(self.J) for _ in keep]
        self.broken = self.broken[keep]
        self.ou = self.ou[keep]
        self._load(states, memory=False)

    def datasets(self, k: int) -> list[dict[str, Any]]:
        """Member k's demonstration set, as the loop records it (an MLflow input dataset)."""
        return [self.demos[k].dataset()] if self.demos else []

    def log_metrics(self) -> list[dict[str, float]]:
        """Each member's episodes since the last call and the update count."""
        return [{**w.drain(), "train/updates": float(self.updates)} for w in self.windows]

    def eval_policy(self, k: int = 0) -> BatchPolicy:
        """Member k's actor (no noise)."""
        actor = self.nets.actor

        def policy(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))[None]
                return actor(x, member=k)[0].numpy()

        return policy

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Member k's networks, replay memory (its own transitions and every priority; the
        demonstrations are identified by their digest), env, noise and counters."""
        rows = slice(k * self.J, (k + 1) * self.J)
        return {
            "nets": self.nets.state_dict(k),
            "memory": self.memory.state_dict(k),
            "demo_digest": self.demos[k].digest if self.demos else "",
            "env": env_rows(self.env, rows),
            "obs": self.obs[rows].copy(),
            "ou": self.ou[k].copy(),
            "noise": self.noise_rngs[k].bit_generator.state,
            "sampling": self.sample_rngs[k].bit_generator.state,
            "window": self.windows[k].state_dict(),
            "global_steps": self.steps,
            "updates": self.updates,
            "credit": self.credit,
            "pretrained": self.pretrained,
        }

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member from its :meth:`state_dict` (all at the same step)."""
        self._load(states, memory=True)

    def _load(self, states: list[dict[str, Any]], memory: bool) -> None:
        if len(states) != self.members:
            raise ValueError(f"got {len(states)} member states for {self.members} members")
        steps = {int(s["global_steps"]) for s in states}
        if len(steps) > 1:
            raise ValueError(f"members of a population must resume at one step, got {sorted(steps)}")
        for k, s in enumerate(states):
            check_digest(s["demo_digest"], self.demos[k] if self.demos else None)
            self.nets.load_state_dict(s["nets"], k)
            self.noise_rngs[k].bit_generator.state = s["noise"]
            self.sample_rngs[k].bit_generator.state = s["sampling"]
            self.windows[k].load_state_dict(s["window"])
            self.ou[k] = s["ou"]
        if memory:
            self.memory.load_state_dict([s["memory"] for s in states])
        self.obs = load_env_rows(self.env, [s["env"] for s in states], [s["obs"] for s in states])
        if self.env.batch is None:  # gym envs restart their episodes (see lwh.envs.gym_task)
            self.memory.end_episodes()
            self.ou[:] = 0.0
            for window in self.windows:
                window.running[:] = 0.0
        self.steps = steps.pop()
        self.updates = int(states[0]["updates"])
        self.credit = float(states[0]["credit"])
        self.pretrained = bool(states[0]["pretrained"])

    def close(self) -> None:
        """Close the envs (idempotent; the state stays readable)."""
        self.env.close()


def make_runner(cfg: DDPGfDConfig, ctxs: list[RunContext]) -> Runner:
    """The population runner."""
    return DDPGfDRunner(cfg, ctxs)
