"""Evaluation of a learned policy (SPEC section 4): its mean action, no prior, no noise, on
a fixed set of tasks from their own seed stream, the same for every run."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lwh.envs.gym_task import GymTask
from lwh.envs.params import NavParams
from lwh.runs.rollout import BatchPolicy, EpisodeStats, joint_policy, run_episodes, run_episodes_grouped
from lwh.schema import EvalSchema

if TYPE_CHECKING:
    from lwh.config import Settings

#: Seed of the evaluation tasks: shared by all runs, algorithms and training seeds (the
#: default of ``eval.seed``).
EVAL_SEED: int = EvalSchema.seed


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


def evaluate_policies(
    policies: list[BatchPolicy],
    params: NavParams,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    reward: str = "sparse",
    record: int = 0,
) -> list[EpisodeStats]:
    """:func:`evaluate_policy` of several policies (a population's members) in one vector
    env: each meets the same tasks and gets the outcomes it would get alone."""
    joint = joint_policy(policies, episodes)
    return run_episodes_grouped(joint, params, episodes, seed, len(policies), reward, episodes, record)


def evaluate_gym_policies(
    policies: list[BatchPolicy], task: GymTask, episodes: int = 100, seed: int = EVAL_SEED
) -> list[EpisodeStats]:
    """Each policy's first episode in each of ``episodes`` envs of a gymnasium task (env i
    seeded ``seed + i`` for every policy), all policies in one vector env. Success: the task
    terminated the episode itself; timeout: it was truncated."""
    G, n = len(policies), episodes
    env = task.make_vector(G * n)
    try:
        obs, _ = env.reset(seed=[seed + i for _ in range(G) for i in range(n)])
        start = np.ones(G * n, dtype=bool)
        running = np.ones(G * n, dtype=bool)
        ret = np.zeros(G * n)
        length = np.zeros(G * n, dtype=np.int64)
        success = np.zeros(G * n, dtype=bool)
        timeout = np.zeros(G * n, dtype=bool)
        while running.any():
            actions = np.concatenate(
                [p(obs[k * n : (k + 1) * n], start[k * n : (k + 1) * n]) for k, p in enumerate(policies)]
            )
            obs, reward, terminated, truncated, _ = env.step(actions)
            ret += np.where(running, reward, 0.0)
            length += running
            ended = running & (terminated | truncated)
            success[ended], timeout[ended] = terminated[ended], truncated[ended] & ~terminated[ended]
            running &= ~ended
            start = terminated | truncated
    finally:
        env.close()
    none = np.zeros(n, dtype=bool)
    return [
        EpisodeStats(success[g * n : (g + 1) * n], none, none, timeout[g * n : (g + 1) * n],
                     ret[g * n : (g + 1) * n], length[g * n : (g + 1) * n])
        for g in range(G)
    ]  # fmt: skip


def evaluate_run_policies(policies: list[BatchPolicy], s: Settings, record: int = 0) -> list[EpisodeStats]:
    """The policies of a population's members on their run's evaluation tasks (UAV or gym)."""
    if s.task is not None:
        return evaluate_gym_policies(policies, s.task, s.eval_episodes, s.eval_seed)
    assert s.params is not None
    return evaluate_policies(policies, s.params, s.eval_episodes, s.eval_seed, s.reward, record=record)


def eval_metrics(stats: EpisodeStats) -> dict[str, float]:
    """The ``eval/...`` metrics of an evaluation."""
    return {
        "eval/success_rate": float(stats.success.mean()),
        "eval/crash_rate": float(stats.crash.mean()),
        "eval/return": float(stats.returns.mean()),
        "eval/episode_length": float(stats.lengths.mean()),
    }


def load_run_policy(run: str | Path) -> tuple[BatchPolicy, Settings, int]:
    """The evaluation policy of a run's checkpoint (a run directory, checkpoint directory or
    file), rebuilt through the algorithm registry from the run's ``config.yaml``.

    Returns:
        The policy, the run's settings, and the env steps the checkpoint was taken at.
    """
    from omegaconf import OmegaConf

    from lwh.algos import ALGOS
    from lwh.checkpoint import find_checkpoint, load_checkpoint
    from lwh.config import validate

    path = find_checkpoint(run)
    state, _ = load_checkpoint(path)
    config = path.parent.parent / "config.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"no config.yaml beside {path.parent} (the run directory)")
    s = validate(OmegaConf.load(config))
    runner = ALGOS[s.algo_name].make(s.algo, [s.context])
    try:
        runner.load_state_dict([state["runner"]])
        return runner.eval_policy(0), s, runner.global_steps
    finally:
        runner.close()


def main(argv: list[str] | None = None) -> None:
    """``python -m lwh.evaluation RUN [--episodes N] [--seed S]``: one JSON line on stdout."""
    import argparse
    import json

    parser = argparse.ArgumentParser(
        prog="python -m lwh.evaluation",
        description="Evaluate a run's checkpointed policy (mean action, no prior, no noise) on N tasks.",
    )
    parser.add_argument("run", help="run directory, checkpoint directory or checkpoint file")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=None, help="task seed (default: the run's eval.seed)")
    args = parser.parse_args(argv)
    from lwh.checkpoint import CheckpointError
    from lwh.config import ConfigError

    try:
        policy, s, steps = load_run_policy(args.run)
    except (FileNotFoundError, CheckpointError, ConfigError) as err:
        raise SystemExit(f"error: {err}") from None
    seed = s.eval_seed if args.seed is None else args.seed
    stats = run_episodes(
        policy, s.params, args.episodes, seed, reward=s.reward, num_envs=min(args.episodes, 500)
    )
    print(json.dumps({"run": str(args.run), "algo": s.algo_name, "prior": s.prior, "seed": s.seed,
                      "steps": steps, "task_seed": seed, **stats.summary()}))  # fmt: skip


if __name__ == "__main__":
    main()
