"""Pieces shared by the on-policy runners: acting, the rollout record, targets, episode stats.

One acting function (the behaviour Gaussian of eq. 18, 22-24, sampled), one rollout
record with its bootstrap values already resolved (truncation vs termination), one GAE.
The synchronous runner collects the J envs of each of its K members at once (one vector
env of K x J envs); each async worker collects its own env; both through :class:`Collector`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from lwh.algos.actor_critic import ActorCritic
from lwh.algos.noise import make_noise
from lwh.engine import namespace, to_numpy
from lwh.priors import RulePrior
from lwh.runs.context import RunContext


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
        rewards, values: (T, ...) r_t and V(s_t).
        next_values: (T, ...) the value to bootstrap from after step t: V(s_{t+1}) inside an
            episode, V(final observation) at a truncation, 0 at a true terminal. Bootstrap on
            truncation, not on termination: the two differ only here.
        episode_end: (T, ...) bool, True where an episode ended at step t (either way); the
            recursion does not cross it.

    Returns:
        (T, ...) advantages, float32; value targets are ``advantages + values``.
    """
    xp = namespace(rewards, values)
    deltas = xp.astype(rewards + gamma * next_values - values, xp.float32)
    carry = xp.astype(gamma * lam * ~episode_end, xp.float32)
    adv = xp.empty_like(deltas)
    running = xp.zeros_like(deltas[0])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + carry[t] * running
        adv[t] = running
    return adv


class Rollout(NamedTuple):
    """T steps of K members' J envs, as collected (time-major, (T, K, J, ...))."""

    obs: np.ndarray  # (T, K, J, D)
    actions: np.ndarray  # (T, K, J, A) the unclipped samples (log-probs are computed on these)
    prior_mu: np.ndarray | None  # (T, K, J, A) the prior's mean, None without a prior
    prior_var: np.ndarray | None  # (T, K, J, A) the prior's variance after decay
    rewards: np.ndarray  # (T, K, J)
    values: np.ndarray  # (T, K, J) V(s_t) of the collecting network
    next_values: np.ndarray  # (T, K, J) bootstrap value after step t (see ``gae``)
    episode_end: np.ndarray  # (T, K, J) bool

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


def _env_rows(state: dict[str, Any], rows: slice | np.ndarray) -> dict[str, Any]:
    """The part of a :meth:`NavBatch.state_dict` that belongs to envs ``rows``."""
    out = {}
    for key, value in state.items():
        if key == "rngs":
            out[key] = [value[i] for i in np.arange(len(value))[rows]]
        else:
            out[key] = value[rows]
    return out


def env_rows(env: Any, rows: slice) -> dict[str, Any] | None:
    """The saved state of envs ``rows`` (None for envs that cannot be saved: gym tasks)."""
    return None if env.batch is None else _env_rows(env.batch.state_dict(), rows)


def load_env_rows(env: Any, states: list[dict[str, Any] | None], obs: list[np.ndarray]) -> np.ndarray:
    """Restore consecutive blocks of envs from :func:`env_rows` and return their
    observations; envs that cannot be saved start fresh episodes instead (seeded from the
    saved observations' hash, so a resumption is repeatable)."""
    if env.batch is not None and all(s is not None for s in states):
        env.batch.load_state_dict(_concat_env_states(states))  # type: ignore[arg-type]
        return np.concatenate([np.asarray(o, dtype=np.float32) for o in obs])
    seed = int(
        np.random.SeedSequence(np.concatenate(obs).view(np.uint32).ravel().tolist()[:64]).generate_state(1)[0]
    )
    fresh, _ = env.reset(seed=seed)
    return np.asarray(to_numpy(fresh), dtype=np.float32)


def _concat_env_states(states: list[dict[str, Any]]) -> dict[str, Any]:
    """Env states of consecutive blocks of envs joined into one."""
    return {
        key: [x for s in states for x in s[key]]
        if key == "rngs"
        else np.concatenate([s[key] for s in states])
        for key in states[0]
    }


class Collector:
    """Steps K members' J envs each with their behaviour policies pi_b ∝ pi_theta * pi_h and
    records rollouts.

    Member k acts with row k of the network, its own action noise, its own prior spread and
    decay, and its own envs (env i seeded ``first_env_seeds[k] + i``): exactly what a run of
    that member alone does. The envs, the network and the rollout are the run's engine's
    (``ctx.engine``); its noise is that engine's (``lwh.algos.noise``); the episode windows
    are host-side.

    Args:
        ctx: the run's task (its ``make_env``, observation and action sizes).
        num_envs: J, envs per member.
        prior: the helper's rules over all K x J envs (None: pi_b = pi_theta, A3C); only its
            mean is used, the spread is each member's.
        prior_var: (K,) each member's prior variance before decay.
        prior_scale: ``prior_scale(k)``, (K,) the factor on each member's prior variance
            (its decay, eq. 25) after the run's steps so far plus ``k`` taken in the current
            rollout (k counts the member's own env steps).
        noises: each member's generator of action noise (the numpy engine draws from it;
            others draw one key from it).
        first_env_seeds: each member's first env seed.
    """

    def __init__(
        self,
        ctx: RunContext,
        num_envs: int,
        prior: RulePrior | None,
        prior_var: np.ndarray,
        prior_scale: Callable[[int], np.ndarray],
        noises: list[np.random.Generator],
        first_env_seeds: list[int],
    ):
        self.ctx = ctx
        self.act_dim = ctx.act_dim
        self.members, self.num_envs = len(noises), num_envs
        if len(first_env_seeds) != self.members or np.shape(prior_var) != (self.members,):
            raise ValueError("need one env seed and one prior variance per member")
        self.engine = ctx.engine
        self.env = self._make_env(self.members)
        self.prior, self.prior_scale = prior, prior_scale
        self.noise = make_noise(list(noises), self.engine)
        self.prior_var = np.asarray(prior_var, dtype=np.float64)
        seeds = [base + i for base in first_env_seeds for i in range(num_envs)]
        self.obs, _ = self.env.reset(seed=seeds)
        self.episode_start = self.engine.asarray(np.ones(self.members * num_envs, dtype=bool))
        self.windows = [EpisodeWindow(num_envs) for _ in range(self.members)]
        #: Members whose actions were not finite (set by ``collect``, cleared by the runner).
        self.broken = np.zeros(self.members, dtype=bool)

    def _make_env(self, members: int) -> Any:
        return self.ctx.make_env(members * self.num_envs)

    def collect(self, net: ActorCritic, steps: int, stop_at_episode_end: bool = False) -> Rollout:
        """Run ``steps`` steps of every env (fewer if ``stop_at_episode_end`` and an episode
        of env 0 ends first: an A3C worker's segment). Acting uses ``net`` as it is now."""
        K, J, obs_dim, A = self.members, self.num_envs, self.obs.shape[1], self.act_dim
        xp, engine = namespace(self.obs), self.engine

        def empty(shape: tuple[int, ...], dtype: Any = xp.float32) -> Any:
            return xp.empty(shape, dtype=dtype, device=engine.device)

        obs_buf = empty((steps, K, J, obs_dim))
        act_buf = empty((steps, K, J, A))
        with_prior = self.prior is not None
        pmu_buf = empty((steps, K, J, A)) if with_prior else None
        pvar_buf = empty((steps, K, J, A)) if with_prior else None
        rew_buf = empty((steps, K, J))
        val_buf = empty((steps + 1, K, J))
        boot = xp.zeros((steps, K, J), dtype=xp.float32, device=engine.device)
        end_buf = empty((steps, K, J), xp.bool)
        t = 0
        while t < steps:
            obs = xp.reshape(self.obs, (K, J, obs_dim))
            obs_buf[t] = obs
            value, mu, var = net.forward(obs)
            if self.prior is not None:
                mu_h, _ = self.prior(self.obs, self.episode_start)
                pmu_buf[t] = xp.reshape(mu_h, (K, J, A))
                spread = (self.prior_var * self.prior_scale(t * J))[:, None, None]
                pvar_buf[t] = spread if engine.is_numpy else engine.asarray(spread, xp.float32)
                mu, var = gaussian_product(mu, var, pmu_buf[t], pvar_buf[t])
            # Sample pi_b; log-probs use this unclipped sample, the env clips it.
            action = mu + xp.sqrt(var) * self.noise.draw(J, A)
            finite = xp.all(xp.isfinite(action), axis=(1, 2))
            if not bool(xp.all(finite)):
                # A member whose network overflowed: flag it (its runner fails it) and keep
                # its envs stepping with zero actions, so the other members are unaffected.
                self.broken |= ~to_numpy(finite)
                action[~finite] = 0.0
            act_buf[t], val_buf[t] = action, value
            self.obs, reward, terminated, truncated, info = self.env.step(xp.reshape(action, (K * J, A)))
            done = terminated | truncated
            rew_buf[t], end_buf[t] = xp.reshape(reward, (K, J)), xp.reshape(done, (K, J))
            if bool(xp.any(truncated)):
                # Bootstrap on truncation (time limit), from the episode's final observation.
                final = net.forward(xp.reshape(info["final_obs"], (K, J, obs_dim))).value
                trunc = xp.reshape(truncated, (K, J))
                boot[t][trunc] = final[trunc]
            self.episode_start = done
            reward_h, done_h, success_h = to_numpy(reward), to_numpy(done), to_numpy(info["success"])
            for k, window in enumerate(self.windows):
                rows = slice(k * J, (k + 1) * J)
                window.add(reward_h[rows], done_h[rows], success_h[rows])
            t += 1
            if stop_at_episode_end and done_h[0]:
                break
        val_buf[t] = net.forward(xp.reshape(self.obs, (K, J, obs_dim))).value
        # V(s_{t+1}) inside episodes; V(final obs) at truncations (boot); 0 at terminals.
        next_val = xp.where(end_buf[:t], boot[:t], val_buf[1 : t + 1])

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

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Member k's envs, observations, action noise, prior state and episode window
        (exact): what a run of that member alone holds."""
        rows = slice(k * self.num_envs, (k + 1) * self.num_envs)
        prior = {}
        if self.prior is not None:
            prior = {key: v[rows].copy() for key, v in self.prior.state_dict().items() if v.size}
        return {
            "env": env_rows(self.env, rows),
            "obs": np.array(to_numpy(self.obs[rows])),
            "episode_start": np.array(to_numpy(self.episode_start[rows])),
            "noise": self.noise.state(k),
            "window": self.windows[k].state_dict(),
            "prior": prior,
        }

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member from its :meth:`state_dict` (one per member, in order)."""
        if len(states) != self.members:
            raise ValueError(f"got {len(states)} member states for {self.members} members")
        obs = load_env_rows(self.env, [s["env"] for s in states], [s["obs"] for s in states])
        self.obs = self.engine.asarray(obs)
        start = np.concatenate([np.asarray(s["episode_start"], dtype=bool) for s in states])
        self.noise.load([s["noise"] for s in states])
        for window, s in zip(self.windows, states, strict=True):
            window.load_state_dict(s["window"])
        if self.env.batch is None:  # gym envs restart their episodes (see lwh.envs.gym_task)
            start[:] = True
            for window in self.windows:
                window.running[:] = 0.0
        self.episode_start = self.engine.asarray(start)
        if self.prior is not None:
            saved = [s["prior"] for s in states]
            if all(saved):
                self.prior.load_state_dict(
                    {key: np.concatenate([np.asarray(p[key]) for p in saved]) for key in saved[0]}
                )
            elif any(saved):
                raise ValueError("some members' checkpoints hold prior state and some do not")

    def keep(self, members: list[int]) -> None:
        """Go on with only ``members`` (indices, in order): the others' envs are dropped."""
        states = [self.state_dict(k) for k in members]
        self.prior_var = self.prior_var[members]
        self.noise.keep(members)
        self.members = len(members)
        self.env.close()
        self.env = self._make_env(self.members)
        self.env.reset(seed=0)  # every env is overwritten by the states below
        self.windows = [EpisodeWindow(self.num_envs) for _ in members]
        self.broken = self.broken[members]
        self.load_state_dict(states)
