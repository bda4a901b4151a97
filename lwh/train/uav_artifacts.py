"""What the UAV simulator adds to a finished run: the final evaluation's trajectories (npz)
and Fig. 5-style plots of the first few (a gymnasium task adds nothing)."""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from lwh.config import Settings
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.runs.rollout import EpisodeStats
from lwh.train.jobs import Member
from lwh.viz import plot_trajectory

#: Trajectories plotted per run.
PLOTTED = 4


def final_artifacts(s: Settings) -> Any:
    """The run's artifact writer for :class:`lwh.train.hooks.Finish` (None: nothing to add)."""
    return None if s.params is None else save_trajectories


def save_trajectories(m: Member, stats: EpisodeStats) -> None:
    """Trajectories (npz) and a Fig. 5-style plot of the first few evaluation episodes."""
    if not stats.trajectories:
        return
    s, params = m.s, m.s.params
    assert params is not None
    path = m.run_dir / "final_trajectories.npz"
    np.savez_compressed(
        path,
        **{f"episode_{k}": t for k, t in enumerate(stats.trajectories)},
        success=stats.success[: len(stats.trajectories)],
    )
    m.tracker.log_artifact(path, "evaluation")
    # Episode k of the evaluation ran env k's first task (k < eval.episodes envs, seeded eval.seed + k).
    shown = min(len(stats.trajectories), PLOTTED)
    env = UavNavVectorEnv(s.eval_episodes, preset=params, reward=s.reward)
    env.reset(seed=s.eval_seed)
    for k in range(shown):
        outcome = "success" if stats.success[k] else ("crash" if stats.crash[k] else "no success")
        fig, _ = plot_trajectory(
            env.scenario(k), stats.trajectories[k], params, title=f"episode {k}: {outcome}"
        )
        png = m.run_dir / f"trajectory_{k}.png"
        fig.savefig(png, dpi=90)
        plt.close(fig)
        m.tracker.log_artifact(png, "evaluation")
