"""Synchronous runner: J envs in one native vector env, batched forward passes.

Each iteration collects a t_max-step segment from all J envs with the behaviour policy, then
takes ``cfg.minibatches`` optimizer steps on it, one per group of env columns. With
``minibatches = J`` (the default) every optimizer step uses one env's t_max-step segment, so
a run makes T / t_max optimizer steps on T samples, exactly as many as the paper's A3C
(J asynchronous workers each stepping after its own t_max steps); ``minibatches = 1``
makes one step per J * t_max samples, J times fewer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from lwh.algos.lwh import (
    ActorCritic,
    LwHConfig,
    Segment,
    make_optimizer,
    numpy_forward,
    numpy_weights,
    prior_variance_scale,
    segment_targets,
    update,
)
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.priors import NaiveLegs, NaivePrior, RulePrior, make_prior


def env_base_seed(seed: int) -> int:
    """The first env seed of a run seeded ``seed`` (envs get base + i), well apart per run."""
    return int(np.random.SeedSequence([seed, 0x5EED]).generate_state(1, np.uint32)[0])


class EpisodeWindow:
    """Returns and outcomes of the episodes finished since the last ``drain``."""

    def __init__(self, num_envs: int):
        self.running = np.zeros(num_envs)
        self.returns: list[float] = []
        self.successes: list[bool] = []

    def add(self, reward: np.ndarray, done: np.ndarray, success: np.ndarray) -> None:
        """Account one step of every env."""
        self.running += reward
        if done.any():
            self.returns.extend(self.running[done].tolist())
            self.successes.extend(success[done].tolist())
            self.running[done] = 0.0

    def drain(self) -> dict[str, float]:
        """Mean return and success rate of the finished episodes, then forget them."""
        if not self.returns:
            return {}
        out = {
            "train/episode_return": float(np.mean(self.returns)),
            "train/success_rate": float(np.mean(self.successes)),
            "train/episodes": float(len(self.returns)),
        }
        self.returns, self.successes = [], []
        return out


class SyncRunner:
    """Collects with J envs at once and updates the shared-nothing model in place."""

    def __init__(
        self,
        cfg: LwHConfig,
        params: NavParams,
        reward: str,
        prior: str,
        num_envs: int,
        seed: int,
        naive_legs: NaiveLegs | None = None,
    ):
        self.cfg = cfg
        self.num_envs = num_envs
        torch.manual_seed(seed)
        self.env = UavNavVectorEnv(
            num_envs, preset=params, reward=reward, autoreset_mode=AutoresetMode.SAME_STEP
        )
        self.prior: RulePrior | None = None
        if cfg.use_prior:
            self.prior = make_prior(prior, params, cfg.sigma_h, cfg.sigma_is_variance, naive_legs)
        self.model = ActorCritic(params.obs_dim)
        self.optimizer = make_optimizer(self.model, cfg)
        self.noise = np.random.default_rng(np.random.SeedSequence([seed, 0xAC7]))
        self.global_steps = 0
        self.obs, _ = self.env.reset(seed=env_base_seed(seed))
        self.episode_start = np.ones(num_envs, dtype=bool)
        self.window = EpisodeWindow(num_envs)

    # -------------------------------------------------------------------- prior
    def prior_std(self) -> float:
        """The prior's current standard deviation (0 without a prior)."""
        if self.prior is None:
            return 0.0
        return self.prior.std * float(
            np.sqrt(prior_variance_scale(self.cfg, self.global_steps, self.num_envs))
        )

    # ------------------------------------------------------------------ iterate
    def iterate(self) -> dict[str, float]:
        """Collect one segment from every env, then update. Returns loss metrics."""
        cfg, n = self.cfg, self.num_envs
        T = cfg.t_max
        # Collect: act with pi_b = pi_theta * pi_h, log-probs on the unclipped sample. Acting
        # runs the network in numpy (same weights); the update recomputes everything in torch.
        weights = numpy_weights(self.model)
        obs_buf = np.empty((T, n, self.obs.shape[1]), dtype=np.float32)
        act_buf = np.empty((T, n, 2), dtype=np.float32)
        pmu_buf = np.empty((T, n, 2), dtype=np.float32)
        pvar_buf = np.empty((T, n, 2), dtype=np.float32)
        rew_buf = np.empty((T, n), dtype=np.float32)
        val_buf = np.empty((T + 1, n), dtype=np.float32)
        next_val = np.zeros((T, n), dtype=np.float32)
        end_buf = np.empty((T, n), dtype=bool)
        for t in range(T):
            obs_buf[t] = self.obs
            value, mu, var = numpy_forward(weights, self.obs)
            if self.prior is not None:
                mu_h, std_h = self.prior(self.obs, self.episode_start)
                var_h = std_h * std_h * prior_variance_scale(cfg, self.global_steps, n)
                pmu_buf[t], pvar_buf[t] = mu_h, var_h
                total = var + var_h
                mu, var = (var * mu_h + var_h * mu) / total, var_h * var / total  # eq. 22-24
            action = mu + np.sqrt(var) * self.noise.standard_normal(mu.shape, dtype=np.float32)
            act_buf[t], val_buf[t] = action, value
            self.obs, reward, terminated, truncated, info = self.env.step(action)
            self.global_steps += n
            done = terminated | truncated
            rew_buf[t], end_buf[t] = reward, done
            if truncated.any():
                # Bootstrap on truncation (time limit), from the episode's final observation.
                next_val[t, truncated] = numpy_forward(weights, info["final_obs"][truncated])[0]
            self.episode_start = done
            self.window.add(reward, done, info["success"])
        val_buf[T] = numpy_forward(weights, self.obs)[0]

        # Targets: V(s_{t+1}) inside episodes; 0 at terminals; V(final) at truncations.
        next_val = np.where(end_buf, next_val, val_buf[1:])
        with torch.no_grad():
            adv, returns = segment_targets(
                torch.from_numpy(rew_buf),
                torch.from_numpy(val_buf[:T]),
                torch.from_numpy(next_val),
                torch.from_numpy(end_buf),
                cfg,
            )

        # Update.
        has_prior = self.prior is not None
        seg = Segment(
            torch.from_numpy(obs_buf),
            torch.from_numpy(act_buf),
            torch.from_numpy(pmu_buf) if has_prior else None,
            torch.from_numpy(pvar_buf) if has_prior else None,
            adv,
            returns,
        )
        return update(self.model, self.optimizer, seg, cfg)

    # -------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Model, optimizer, generators, counters, env and prior state: an exact snapshot."""
        state: dict[str, Any] = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "noise": self.noise.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "global_steps": self.global_steps,
            "obs": self.obs.copy(),
            "episode_start": self.episode_start.copy(),
            "env": self.env.batch.state_dict(),
            "window": (self.window.running.copy(), list(self.window.returns), list(self.window.successes)),
        }
        if isinstance(self.prior, NaivePrior):
            state["naive"] = (
                self.prior.east_leg.copy(),
                self.prior.tol_ns_m.copy(),
                self.prior.tol_ew_m.copy(),
            )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict` snapshot."""
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.noise.bit_generator.state = state["noise"]
        torch.set_rng_state(state["torch_rng"])
        self.global_steps = int(state["global_steps"])
        self.obs = np.array(state["obs"])
        self.episode_start = np.array(state["episode_start"])
        self.env.batch.load_state_dict(state["env"])
        running, returns, successes = state["window"]
        self.window.running, self.window.returns, self.window.successes = (
            np.array(running),
            returns,
            successes,
        )
        if "naive" in state and isinstance(self.prior, NaivePrior):
            east, ns, ew = state["naive"]
            self.prior.east_leg, self.prior.tol_ns_m, self.prior.tol_ew_m = east.copy(), ns.copy(), ew.copy()
