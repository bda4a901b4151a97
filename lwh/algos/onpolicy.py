"""Pieces shared by the on-policy runners: acting, the rollout record, targets, episode stats.

One acting function (the behaviour Gaussian of eq. 18, 22-24, sampled), one rollout
record with its bootstrap values already resolved (truncation vs termination), one GAE.
The synchronous runner collects J envs at once; each async worker collects its own env;
both through :class:`Collector`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from gymnasium.vector import AutoresetMode

from lwh.algos.actor_critic import ActorCritic
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.priors import RulePrior


def env_base_seed(seed: int) -> int:
    """The first env seed of a run seeded ``seed`` (envs get base + i), well apart per run."""
    return int(np.random.SeedSequence([seed, 0x5EED]).generate_state(1, np.uint32)[0])


def gaussian_product(
    mu_theta: np.ndarray, var_theta: np.ndarray, mu_h: np.ndarray, var_h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of the normalised product of two diagonal Gaussians (eq. 22-24).

    ``var_b = var_h var_theta / (var_h + var_theta)``,
    ``mu_b = (var_theta mu_h + var_h mu_theta) / (var_theta + var_h)``.
    """
    total = var_theta + var_h
    return (var_theta * mu_h + var_h * mu_theta) / total, var_h * var_theta / total


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    episode_end: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates over a (T, N) segment.

    Args:
        rewards, values: (T, N) r_t and V(s_t).
        next_values: (T, N) the value to bootstrap from after step t: V(s_{t+1}) inside an
            episode, V(final observation) at a truncation, 0 at a true terminal. Bootstrap on
            truncation, not on termination: the two differ only here.
        episode_end: (T, N) bool, True where an episode ended at step t (either way); the
            recursion does not cross it.

    Returns:
        (T, N) advantages, float32; value targets are ``advantages + values``.
    """
    deltas = (rewards + gamma * next_values - values).astype(np.float32)
    carry = (gamma * lam * ~episode_end).astype(np.float32)
    adv = np.empty_like(deltas)
    running = np.zeros_like(deltas[0])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + carry[t] * running
        adv[t] = running
    return adv


class Rollout(NamedTuple):
    """T steps of N envs, as collected (time-major, (T, N, ...))."""

    obs: np.ndarray  # (T, N, D)
    actions: np.ndarray  # (T, N, A) the unclipped samples (log-probs are computed on these)
    prior_mu: np.ndarray | None  # (T, N, A) the prior's mean, None without a prior
    prior_var: np.ndarray | None  # (T, N, A) the prior's variance after decay
    rewards: np.ndarray  # (T, N)
    values: np.ndarray  # (T, N) V(s_t) of the collecting network
    next_values: np.ndarray  # (T, N) bootstrap value after step t (see ``gae``)
    episode_end: np.ndarray  # (T, N) bool

    def targets(self, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Advantages and value targets (Algorithm 1 l.14), from the collecting values."""
        adv = gae(self.rewards, self.values, self.next_values, self.episode_end, gamma, lam)
        return adv, adv + self.values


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

    def state_dict(self) -> dict[str, Any]:
        """Running returns and the episodes not yet drained."""
        return {
            "running": self.running.copy(),
            "returns": list(self.returns),
            "successes": list(self.successes),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`."""
        self.running = np.array(state["running"], dtype=np.float64)
        self.returns = [float(x) for x in state["returns"]]
        self.successes = [bool(x) for x in state["successes"]]


class Collector:
    """Steps J envs with the behaviour policy pi_b ∝ pi_theta * pi_h and records rollouts.

    Args:
        prior: the helper (None: pi_b = pi_theta, A3C).
        prior_scale: ``prior_scale(k)``, the factor on the prior's variance (its decay,
            eq. 25) after the run's steps so far plus ``k`` taken in the current rollout.
        noise: the generator of the action noise.
        first_env_seed: env i is seeded ``first_env_seed + i``.
    """

    def __init__(
        self,
        params: NavParams,
        reward: str,
        num_envs: int,
        prior: RulePrior | None,
        prior_scale: Callable[[int], float],
        noise: np.random.Generator,
        first_env_seed: int,
    ):
        self.env = UavNavVectorEnv(
            num_envs, preset=params, reward=reward, autoreset_mode=AutoresetMode.SAME_STEP
        )
        self.num_envs = num_envs
        self.prior, self.prior_scale, self.noise = prior, prior_scale, noise
        self.obs, _ = self.env.reset(seed=first_env_seed)
        self.episode_start = np.ones(num_envs, dtype=bool)
        self.window = EpisodeWindow(num_envs)

    def collect(self, net: ActorCritic, steps: int, stop_at_episode_end: bool = False) -> Rollout:
        """Run ``steps`` steps of every env (fewer if ``stop_at_episode_end`` and an episode
        of env 0 ends first: an A3C worker's segment). Acting uses ``net`` as it is now."""
        n, obs_dim = self.num_envs, self.obs.shape[1]
        obs_buf = np.empty((steps, n, obs_dim), dtype=np.float32)
        act_buf = np.empty((steps, n, 2), dtype=np.float32)
        with_prior = self.prior is not None
        pmu_buf = np.empty((steps, n, 2), dtype=np.float32) if with_prior else None
        pvar_buf = np.empty((steps, n, 2), dtype=np.float32) if with_prior else None
        rew_buf = np.empty((steps, n), dtype=np.float32)
        val_buf = np.empty((steps + 1, n), dtype=np.float32)
        boot = np.zeros((steps, n), dtype=np.float32)
        end_buf = np.empty((steps, n), dtype=bool)
        t = 0
        while t < steps:
            obs_buf[t] = self.obs
            value, mu, var = net.forward(self.obs)
            if self.prior is not None:
                mu_h, std_h = self.prior(self.obs, self.episode_start)
                pmu_buf[t], pvar_buf[t] = mu_h, std_h * std_h * self.prior_scale(t * n)
                mu, var = gaussian_product(mu, var, pmu_buf[t], pvar_buf[t])
            # Sample pi_b; log-probs use this unclipped sample, the env clips it.
            action = mu + np.sqrt(var) * self.noise.standard_normal(mu.shape, dtype=np.float32)
            act_buf[t], val_buf[t] = action, value
            self.obs, reward, terminated, truncated, info = self.env.step(action)
            done = terminated | truncated
            rew_buf[t], end_buf[t] = reward, done
            if truncated.any():
                # Bootstrap on truncation (time limit), from the episode's final observation.
                boot[t, truncated] = net.forward(info["final_obs"][truncated]).value
            self.episode_start = done
            self.window.add(reward, done, info["success"])
            t += 1
            if stop_at_episode_end and done[0]:
                break
        val_buf[t] = net.forward(self.obs).value
        # V(s_{t+1}) inside episodes; V(final obs) at truncations (boot); 0 at terminals.
        next_val = np.where(end_buf[:t], boot[:t], val_buf[1 : t + 1])

        def cut(x: np.ndarray | None) -> np.ndarray | None:
            return None if x is None else x[:t]

        return Rollout(
            obs_buf[:t],
            act_buf[:t],
            cut(pmu_buf),
            cut(pvar_buf),
            rew_buf[:t],
            val_buf[:t],
            next_val,
            end_buf[:t],
        )

    def state_dict(self) -> dict[str, Any]:
        """Envs, current observations, action noise, prior and episode window: exact."""
        return {
            "env": self.env.batch.state_dict(),
            "obs": self.obs.copy(),
            "episode_start": self.episode_start.copy(),
            "noise": self.noise.bit_generator.state,
            "window": self.window.state_dict(),
            "prior": self.prior.state_dict() if self.prior is not None else {},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict`."""
        self.env.batch.load_state_dict(state["env"])
        self.obs = np.array(state["obs"], dtype=np.float32)
        self.episode_start = np.array(state["episode_start"], dtype=bool)
        self.noise.bit_generator.state = state["noise"]
        self.window.load_state_dict(state["window"])
        if self.prior is not None:
            self.prior.load_state_dict(state["prior"])
