"""Run a fixed number of episodes of a batched policy and count their outcomes.

Used by the prior evaluation command and by the learners' evaluation. The tasks depend only
on ``seed`` and ``num_envs`` (env i draws its tasks from the stream seeded ``seed + i``;
the simulator's dynamics are deterministic), so every policy evaluated with the same seed
meets the same tasks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from gymnasium.vector import AutoresetMode

from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv

#: policy(obs (N, D), episode_start (N,) bool) -> actions (N, 2)
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class MemberPolicy:
    """Member ``k``'s policy of a population whose members act in one call: ``joint(obs)``
    maps every member's observations (K, n, D) to their actions (K, n, A). Evaluating all
    members of one population (``joint_policy``) then costs one call a step, not K."""

    joint: Callable[[np.ndarray], np.ndarray]
    k: int
    members: int

    def __call__(self, obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        return self.joint(np.repeat(obs[None], self.members, axis=0))[self.k]


def joint_policy(policies: list[BatchPolicy], n: int) -> BatchPolicy:
    """One policy acting for all ``policies`` over consecutive blocks of ``n`` envs: one call a
    step where they are every member of one population in order (:class:`MemberPolicy`),
    else each policy on its block."""
    first = policies[0]
    if (
        isinstance(first, MemberPolicy)
        and first.members == len(policies)
        and all(
            isinstance(p, MemberPolicy) and p.joint == first.joint and p.k == k
            for k, p in enumerate(policies)
        )
    ):
        K = len(policies)
        return lambda obs, start: first.joint(obs.reshape(K, n, obs.shape[-1])).reshape(K * n, -1)

    def each(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [p(obs[k * n : (k + 1) * n], start[k * n : (k + 1) * n]) for k, p in enumerate(policies)]
        )

    return each


@dataclass
class EpisodeStats:
    """Outcomes of a set of episodes, in the order they were assigned."""

    success: np.ndarray  # (E,) bool
    crash: np.ndarray
    lost: np.ndarray
    timeout: np.ndarray
    returns: np.ndarray  # (E,) float
    lengths: np.ndarray  # (E,) int
    trajectories: list[np.ndarray] = field(default_factory=list)  # each (T+1, 3): x, y, speed

    @property
    def episodes(self) -> int:
        """Number of episodes."""
        return int(self.success.size)

    def summary(self) -> dict[str, float | int | list[float]]:
        """Rates, mean return and length, and a 95% Wilson interval of the success rate."""
        n = self.episodes
        return {
            "episodes": n,
            "success_rate": float(self.success.mean()),
            "crash_rate": float(self.crash.mean()),
            "lost_rate": float(self.lost.mean()),
            "timeout_rate": float(self.timeout.mean()),
            "success_ci95": list(wilson_interval(int(self.success.sum()), n)),
            "mean_return": float(self.returns.mean()),
            "mean_length": float(self.lengths.mean()),
        }


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default)."""
    if n <= 0:
        raise ValueError(f"need at least one trial, got n={n}")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def run_episodes(
    policy: BatchPolicy,
    params: NavParams,
    episodes: int,
    seed: int,
    reward: str = "sparse",
    num_envs: int = 64,
    record: int = 0,
    progress: Callable[[int, int, int], None] | None = None,
) -> EpisodeStats:
    """Run exactly ``episodes`` episodes of ``policy``.

    Episode k runs in env ``k % num_envs`` as that env's ``k // num_envs``-th task, so the
    set of tasks does not depend on how long episodes last and no selection bias arises.

    Args:
        record: keep the (x, y, speed) trajectory of the first ``record`` episodes.
        progress: called as ``progress(done, episodes, successes)`` after each step that
            finished an episode.
    """
    return run_episodes_grouped(policy, params, episodes, seed, 1, reward, num_envs, record, progress)[0]


def run_episodes_grouped(
    policy: BatchPolicy,
    params: NavParams,
    episodes: int,
    seed: int,
    groups: int,
    reward: str = "sparse",
    num_envs: int = 64,
    record: int = 0,
    progress: Callable[[int, int, int], None] | None = None,
) -> list[EpisodeStats]:
    """:func:`run_episodes` for ``groups`` policies at once, in one vector env.

    Group g owns envs ``g * n .. (g + 1) * n - 1`` (n = ``num_envs``), seeded as
    :func:`run_episodes` seeds its n envs, so every group meets the same tasks in the same
    order and its outcomes are those it would have alone. ``policy`` acts for all groups
    at once: obs (G * n, D) in group order.

    Returns:
        One :class:`EpisodeStats` per group.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if groups < 1:
        raise ValueError(f"groups must be >= 1, got {groups}")
    n = max(1, min(num_envs, episodes))
    total = groups * n
    env = UavNavVectorEnv(total, preset=params, reward=reward, autoreset_mode=AutoresetMode.SAME_STEP)
    obs, info = env.reset(seed=[seed + i for _ in range(groups) for i in range(n)])
    group = np.repeat(np.arange(groups), n)
    episode_id = np.tile(np.arange(n), groups)  # the episode index each env is running
    ret = np.zeros(total)
    length = np.zeros(total, dtype=np.int64)
    out = {k: np.zeros((groups, episodes), dtype=bool) for k in ("success", "crash", "lost", "timeout")}
    returns = np.zeros((groups, episodes))
    lengths = np.zeros((groups, episodes), dtype=np.int64)
    paths: dict[tuple[int, int], list[tuple[float, float, float]]] = {
        (int(group[j]), int(k)): [(*info["position"][j], info["speed"][j])]
        for j, k in enumerate(episode_id)
        if k < record
    }
    start = np.ones(total, dtype=bool)
    done_count = 0
    while done_count < groups * episodes:
        actions = policy(obs, start)
        obs, reward, terminated, truncated, info = env.step(actions)
        active = episode_id < episodes
        ret += reward
        length += 1
        for j in np.flatnonzero(active & (episode_id < record)):
            paths[int(group[j]), int(episode_id[j])].append((*info["position"][j], info["speed"][j]))
        start = terminated | truncated
        finished = np.flatnonzero(start & active)
        if finished.size:
            at = (group[finished], episode_id[finished])
            out["success"][at] = info["success"][finished]
            out["crash"][at] = info["crash"][finished]
            out["lost"][at] = info["lost"][finished]
            out["timeout"][at] = truncated[finished]
            returns[at] = ret[finished]
            lengths[at] = length[finished]
            done_count += finished.size
            if progress is not None:
                progress(done_count, groups * episodes, int(out["success"].sum()))
        restarted = np.flatnonzero(start)
        ret[restarted] = 0.0
        length[restarted] = 0
        episode_id[restarted] += n
        for j in restarted:
            k = int(episode_id[j])
            if k < record and k < episodes:
                paths[int(group[j]), k] = [(*env.batch.position[j], env.batch.speed[j])]
    stats = []
    for g in range(groups):
        kept = [np.asarray(paths[g, k]) for k in range(min(record, episodes)) if (g, k) in paths]
        outcome = (out["success"][g], out["crash"][g], out["lost"][g], out["timeout"][g])
        stats.append(EpisodeStats(*outcome, returns[g], lengths[g], kept))
    return stats
