"""``train(cfg)``: one run from a composed config to a tracked, checkpointed result."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from threadpoolctl import threadpool_limits

from lwh.algos import ALGOS, Runner
from lwh.checkpoint import (
    CHECKPOINT_NAME,
    PREVIOUS_NAME,
    CheckpointError,
    find_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from lwh.config import ConfigError, Settings, flatten, validate
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.evaluation import eval_metrics, evaluate_policy
from lwh.progress import ProgressLine
from lwh.rollout import EpisodeStats
from lwh.tracking import NullTracker, Tracker
from lwh.viz import plot_trajectory

log = logging.getLogger(__name__)

#: Keys that may differ between a run and its resumption.
RESUMABLE_KEYS = ("train.resume_from", "train.total_steps", "tracking.flush_every_s")


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's pre-emption) is handled like Ctrl-C: the run ends KILLED."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def git_tags(directory: Path) -> dict[str, str]:
    """``git.commit`` and ``git.dirty`` of the repository at ``directory`` (if any)."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"git.commit": "unknown", "git.dirty": "unknown"}
    return {"git.commit": commit, "git.dirty": str(bool(status.strip())).lower()}


def make_tracker(
    s: Settings, launch_dir: Path, run_name: str, tags: dict[str, str], resume_run_id: str | None
) -> Tracker:
    """MLflow (default) or nothing."""
    if s.tracking_backend == "none":
        return NullTracker()
    from lwh.tracking.mlflow_tracker import MlflowTracker, default_tracking_uri

    uri = s.tracking_uri or default_tracking_uri(launch_dir)
    return MlflowTracker(
        uri, s.experiment, launch_dir / "mlruns", run_name, tags, resume_run_id, s.flush_every_s
    )


def _check_resumable(saved: dict[str, Any], now: dict[str, Any]) -> None:
    diff = sorted(k for k in set(saved) | set(now) if k not in RESUMABLE_KEYS and saved.get(k) != now.get(k))
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff[:5])
        raise ConfigError(f"cannot resume: the config differs from the checkpoint's ({shown})")


def train(
    cfg: DictConfig,
    run_dir: Path | None = None,
    launch_dir: Path | None = None,
    overrides: list[str] | None = None,
) -> dict[str, float]:
    """Train one run: validate, (resume,) collect and update, evaluate, track, checkpoint.

    Args:
        cfg: the composed config (conf/config.yaml).
        run_dir: where checkpoints and files go (Hydra's output dir).
        launch_dir: where the command was started (the default MLflow store lives there).
        overrides: the command-line overrides, recorded as a tag.

    Returns:
        The final evaluation's metrics.
    """
    s = validate(cfg)
    run_dir = Path(run_dir or Path.cwd())
    launch_dir = Path(launch_dir or Path.cwd())
    flat = flatten(cfg)
    ckpt_state: dict[str, Any] | None = None
    if s.resume_from is not None:
        try:
            ckpt_path = find_checkpoint(s.resume_from)
        except FileNotFoundError as err:
            raise ConfigError(f"train.resume_from: {err}") from None
        run_dir = ckpt_path.parent.parent  # keep writing into the original run's directory
    else:
        # A re-queued job restarts in place.
        ckpt_path = run_dir / "checkpoints" / CHECKPOINT_NAME
        if not ckpt_path.is_file() and (run_dir / "checkpoints" / PREVIOUS_NAME).is_file():
            ckpt_path = run_dir / "checkpoints" / PREVIOUS_NAME
    if ckpt_path.is_file():
        try:
            ckpt_state, _ = load_checkpoint(ckpt_path)
        except CheckpointError as err:
            raise ConfigError(str(err)) from None
        _check_resumable(ckpt_state["config"], flat)

    if ckpt_state is not None and ckpt_state.get("finished"):
        done = ckpt_state["runner"]["global_steps"]
        if done >= s.total_steps:
            raise ConfigError(
                f"the run in {run_dir} already finished at {done} steps; "
                "raise train.total_steps to continue it"
            )
    torch.set_num_threads(s.torch_threads)
    # numpy's BLAS (acting, evaluation) on tiny matrices: threads only contend.
    threadpool_limits(1, user_api="blas")
    run_name = f"{s.algo_name}-{s.prior}-s{s.seed}"
    tags = {
        **git_tags(Path(__file__).resolve().parent),
        "hydra.overrides": " ".join(overrides or []),
        "run_dir": str(run_dir.resolve()),
    }
    resume_id = ckpt_state.get("run_id") if ckpt_state else None
    tracker = make_tracker(s, launch_dir, run_name, tags, resume_id)
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (some launchers): leave signals alone
        previous = None
    status = "FAILED"
    runner: Runner | None = None
    try:
        runner = ALGOS[s.algo_name].make(s.algo, s.context)
        if not isinstance(runner, Runner):
            raise TypeError(f"algo={s.algo_name}: its factory returned {type(runner).__name__}, not a Runner")
        result = _train_loop(s, cfg, flat, run_dir, tracker, ckpt_state, runner)
        status = "FINISHED"
        return result
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        if runner is not None:
            runner.close()
        tracker.close(status)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _train_loop(
    s: Settings,
    cfg: DictConfig,
    flat: dict[str, Any],
    run_dir: Path,
    tracker: Tracker,
    ckpt_state: dict[str, Any] | None,
    runner: Runner,
) -> dict[str, float]:
    params = s.params
    ckpt_dir = run_dir / "checkpoints"
    next_log, next_eval, next_ckpt = 0, 0, s.checkpoint_every
    losses: list[dict[str, float]] = []
    if ckpt_state is not None:
        runner.load_state_dict(ckpt_state["runner"])
        next_log, next_eval, next_ckpt = ckpt_state["next"]
        losses = ckpt_state["pending_losses"]
        log.info("resumed from step %d", runner.global_steps)
    else:
        tracker.log_params(flat)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
        tracker.log_artifact(run_dir / "config.yaml")

    progress = ProgressLine(
        f"{s.algo_name}/{s.prior} seed {s.seed}", total=s.total_steps, start=runner.global_steps
    )
    timed = _TimedTracker(tracker)
    tracker = timed
    t_start = time.perf_counter()
    last_eval = ""
    t_window, steps_window = time.perf_counter(), runner.global_steps
    eval_seconds = 0.0
    while runner.global_steps < s.total_steps:
        if runner.global_steps >= next_eval:
            t0, at = time.perf_counter(), runner.global_steps  # the policy's step, taken first
            metrics = eval_metrics(
                evaluate_policy(runner.eval_policy(), params, s.eval_episodes, s.eval_seed, s.reward)
            )
            eval_seconds += time.perf_counter() - t0
            tracker.log_metrics(metrics, at)
            last_eval = f"eval success {metrics['eval/success_rate']:.2f}"
            next_eval += s.eval_every
        losses.append(runner.iterate())
        steps = runner.global_steps
        if steps >= next_log:
            elapsed = time.perf_counter() - t_window
            metrics = {k: float(np.mean([x[k] for x in losses])) for k in losses[0]}
            metrics.update(runner.log_metrics())
            metrics["train/fps"] = (steps - steps_window) / max(elapsed, 1e-9)
            tracker.log_metrics(metrics, steps)
            losses, t_window, steps_window = [], time.perf_counter(), steps
            next_log += s.log_every
        if steps >= next_ckpt:
            tracker.flush()
            save_checkpoint(
                {
                    "runner": runner.state_dict(),
                    "next": (next_log, next_eval, next_ckpt + s.checkpoint_every),
                    "pending_losses": losses,
                    "config": flat,
                    "run_id": tracker.run_id,
                },
                ckpt_dir,
            )
            next_ckpt += s.checkpoint_every
        progress.update(steps, last_eval)
    progress.close()
    # Stop the runner first (async workers would go on updating the weights), so that the
    # final evaluation, the final checkpoint and result.json all see the same policy.
    runner.close()

    # Final evaluation, with trajectories kept and plotted.
    stats = evaluate_policy(
        runner.eval_policy(), params, s.eval_episodes, s.eval_seed, s.reward, record=s.eval_trajectories
    )
    final = eval_metrics(stats)
    tracker.log_metrics(final, runner.global_steps)
    save_checkpoint(
        {
            "runner": runner.state_dict(),
            "next": (next_log, next_eval, next_ckpt),
            "pending_losses": [],
            "config": flat,
            "run_id": tracker.run_id,
            "finished": True,
        },
        ckpt_dir,
    )
    tracker.log_artifact(ckpt_dir / CHECKPOINT_NAME, "checkpoints")
    _save_final_artifacts(stats, params, s, run_dir, tracker)
    wall = time.perf_counter() - t_start
    timing = {
        "wall_s": round(wall, 2),
        "eval_s": round(eval_seconds, 2),
        "tracking_s": round(timed.seconds, 2),
        "steps": runner.global_steps,
    }
    (run_dir / "result.json").write_text(json.dumps({**final, **timing}, indent=2))
    log.info(
        "final %s; wall %.0f s, evaluation %.1f s (%.1f%%), tracking %.1f s (%.1f%%)",
        json.dumps(final),
        wall,
        eval_seconds,
        100 * eval_seconds / wall,
        timed.seconds,
        100 * timed.seconds / wall,
    )
    return final


class _TimedTracker:
    """Wraps a tracker and adds up the time spent in it (reported in result.json)."""

    def __init__(self, inner: Tracker):
        self.inner, self.seconds = inner, 0.0
        self.run_id = inner.run_id

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.inner, name)
        if not callable(attr):
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def _save_final_artifacts(
    stats: EpisodeStats, params: NavParams, s: Settings, run_dir: Path, tracker: Tracker
) -> None:
    """Trajectories (npz) and a Fig. 5-style plot of the first few evaluation episodes."""
    if not stats.trajectories:
        return
    path = run_dir / "final_trajectories.npz"
    np.savez_compressed(
        path,
        **{f"episode_{k}": t for k, t in enumerate(stats.trajectories)},
        success=stats.success[: len(stats.trajectories)],
    )
    tracker.log_artifact(path, "evaluation")
    # Episode k of the evaluation ran env k's first task (k < eval.episodes envs, seeded eval.seed + k).
    shown = min(len(stats.trajectories), 4)
    env = UavNavVectorEnv(s.eval_episodes, preset=params, reward=s.reward)
    env.reset(seed=s.eval_seed)
    for k in range(shown):
        outcome = "success" if stats.success[k] else ("crash" if stats.crash[k] else "no success")
        fig, _ = plot_trajectory(
            env.scenario(k), stats.trajectories[k], params, title=f"episode {k}: {outcome}"
        )
        png = run_dir / f"trajectory_{k}.png"
        fig.savefig(png, dpi=90)
        plt.close(fig)
        tracker.log_artifact(png, "evaluation")
