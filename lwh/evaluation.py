"""Evaluation of a learned policy (SPEC section 4): its mean action, no prior, no noise, on
a fixed set of tasks from their own seed stream, the same for every run."""

from __future__ import annotations

from lwh.envs.params import NavParams
from lwh.rollout import BatchPolicy, EpisodeStats, run_episodes

#: Seed of the evaluation tasks: shared by all runs, algorithms and training seeds.
EVAL_SEED = 20_240_601


def evaluate_policy(
    policy: BatchPolicy,
    params: NavParams,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    reward: str = "sparse",
    record: int = 0,
) -> EpisodeStats:
    """Run ``episodes`` fixed tasks with ``policy`` (a runner's ``eval_policy()``)."""
    return run_episodes(policy, params, episodes, seed, reward=reward, num_envs=episodes, record=record)


def eval_metrics(stats: EpisodeStats) -> dict[str, float]:
    """The ``eval/...`` metrics of an evaluation."""
    return {
        "eval/success_rate": float(stats.success.mean()),
        "eval/crash_rate": float(stats.crash.mean()),
        "eval/return": float(stats.returns.mean()),
        "eval/episode_length": float(stats.lengths.mean()),
    }
