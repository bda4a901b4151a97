"""Evaluation of a learned policy (SPEC section 4): its mean action, no prior, no noise, on
a fixed set of tasks from their own seed stream, the same for every run."""

from __future__ import annotations

import numpy as np
import torch

from lwh.algos.lwh import ActorCritic, numpy_forward, numpy_weights
from lwh.envs.params import NavParams
from lwh.rollout import EpisodeStats, run_episodes

#: Seed of the evaluation tasks: shared by all runs, algorithms and training seeds.
EVAL_SEED = 20_240_601


def evaluate_policy(
    model: ActorCritic,
    params: NavParams,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    reward: str = "sparse",
    record: int = 0,
) -> EpisodeStats:
    """Run ``episodes`` fixed tasks with the learned policy's mean action."""
    with torch.no_grad():
        weights = numpy_weights(model)

    def mean_action(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        return numpy_forward(weights, obs)[1]

    return run_episodes(mean_action, params, episodes, seed, reward=reward, num_envs=episodes, record=record)


def eval_metrics(stats: EpisodeStats) -> dict[str, float]:
    """The ``eval/...`` metrics of an evaluation."""
    return {
        "eval/success_rate": float(stats.success.mean()),
        "eval/crash_rate": float(stats.crash.mean()),
        "eval/return": float(stats.returns.mean()),
        "eval/episode_length": float(stats.lengths.mean()),
    }
