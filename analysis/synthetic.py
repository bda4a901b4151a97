"""Synthetic MLflow stores of known values, for the tests and ``benchmarks/analysis_load.py``.

Runs are written either through :class:`mlflow.tracking.MlflowClient` (:func:`write_client`,
as training writes them) or, for large stores, row by row into the sqlite tables the client
writes (:func:`write_sql`: runs, params, tags, metrics, latest_metrics); a test checks that
both give the same load. :func:`empty_store` makes the empty schema once (MLflow's migrations
take ~10 s) and copies it from a cache afterwards.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lwh.schema import EvalSchema
from lwh.tracking.bulk import BulkRun, insert_runs

EVAL_KEYS = ("eval/success_rate", "eval/return", "eval/crash_rate", "eval/episode_length")


@dataclass
class SynthRun:
    """A run to write: its experiment, flattened params, status and metric histories
    (``{key: [(step, value), ...]}``); ``trajectories``: the arrays of a
    ``final_trajectories.npz`` (``episode_<k>`` of shape (T + 1, 3), ``success`` (K,))."""

    experiment: str
    params: dict[str, Any]
    status: str = "FINISHED"
    metrics: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)
    trajectories: dict[str, np.ndarray] | None = None
    name: str = ""
    start_time: int = 1_700_000_000_000


def params(
    algo: str = "lwh",
    prior: str = "senavo",
    seed: int = 0,
    sigma_h: float = 0.4,
    beta: float = 5e-5,
    reward: str = "sparse",
    budget: int = 2_000_000,
    update: str | None = "sequential",
    env: str = "paper",
    eval_every: int = 500_000,
    eval_episodes: int = 8,
    **extra: Any,
) -> dict[str, Any]:
    """A flattened config as ``run.py`` logs it (a subset of the keys). DDPGfD's learner has
    other ``algo.*`` keys and no ``algo.update``."""
    p: dict[str, Any] = {
        "algo": algo,
        "algo.name": algo,
        "prior": prior,
        "prior.name": prior,
        "prior.sigma_is_variance": False,
        "reward": reward,
        "reward.name": reward,
        "env": env,
        "env.preset": env,
        "env.overrides": "{}",
        "env.id": None,
        "eval.every": eval_every,
        "eval.episodes": eval_episodes,
        "eval.seed": EvalSchema.seed,
        "seed": seed,
        "sigma_h": sigma_h,
        "beta": beta,
        "train.total_steps": budget,
        "train.num_envs": 16,
        "train.log_every": 20_000,
        "tracking.experiment": "synthetic",
    }
    if algo == "ddpgfd":
        p |= {"algo.actor_lr": 1e-4, "algo.critic_lr": 1e-3, "algo.batch_size": 64, "algo.n_step": 10}
    else:
        p |= {
            "algo.lr": 1e-4,
            "algo.t_max": 20,
            "algo.gamma": 0.99,
            "algo.gae_lambda": 1.0,
            "algo.amsgrad": True,
            "algo.entropy_coef": 0.01,
            "algo.value_coef": 0.5,
            "algo.use_prior": algo != "a3c",
            "algo.minibatches": None,
        }
        if update is not None:
            p["algo.update"] = update
    return p | extra


def eval_steps(budget: int, every: int, offset: int = 160) -> list[int]:
    """Evaluation steps as the sync runner logs them: 0, then just past each multiple of
    ``every`` (a rollout of 16 x 20 steps overshoots by ``offset``), then the budget."""
    steps = [0] + [k * every + offset for k in range(1, budget // every)]
    return [*steps, budget]


def flight(run_params: dict[str, Any], episode: int, speed_mps: float = 10.0) -> np.ndarray:
    """A straight flight from evaluation task ``episode``'s departure to its destination, as
    the (T + 1, 3) rows of x, y, speed a run's final evaluation records."""
    from lwh.envs import UavNavVectorEnv

    env = UavNavVectorEnv(int(run_params["eval.episodes"]), preset=str(run_params["env"]))
    env.reset(seed=int(run_params["eval.seed"]))
    sc = env.scenario(episode)
    start, goal = np.asarray(sc.start), np.asarray(sc.goal)
    n = max(2, int(np.ceil(np.linalg.norm(goal - start) / speed_mps)))
    xy = start + (goal - start) * np.linspace(0.0, 1.0, n + 1)[:, None]
    speed = np.full(n + 1, speed_mps)
    speed[0] = 0.0
    return np.column_stack([xy, speed])


# -- the empty store -----------------------------------------------------------------------------------


def empty_store(path: Path, cache_dir: Path | None = None) -> Path:
    """An empty MLflow sqlite store at ``path``, copied from ``cache_dir`` when a store of this
    MLflow version is there (else made by MlflowClient and cached)."""
    import mlflow

    from lwh.tracking.store import open_store

    cached = None if cache_dir is None else Path(cache_dir) / f"empty-mlflow-{mlflow.__version__}.db"
    if cached is not None and cached.is_file():
        shutil.copyfile(cached, path)
        return path
    open_store(f"sqlite:///{path.resolve()}").search_experiments()
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(f".{uuid.uuid4().hex}.tmp")
        shutil.copyfile(path, tmp)
        tmp.replace(cached)
    return path


def _experiments(client: Any, names: Sequence[str], artifact_root: Path) -> dict[str, str]:
    ids = {}
    for name in dict.fromkeys(names):
        exp = client.get_experiment_by_name(name)
        ids[name] = (
            exp.experiment_id
            if exp is not None
            else client.create_experiment(name, artifact_location=(artifact_root / name).resolve().as_uri())
        )
    return ids


def _text(v: Any) -> str:
    return str(v)


def _value(v: float) -> float:
    return 0.0 if np.isnan(v) else float(v)


# -- writers -----------------------------------------------------------------------------------------


def write_client(uri: str, runs: Sequence[SynthRun], artifact_root: Path) -> list[str]:
    """Write ``runs`` through MlflowClient (create_run, log_batch, log_artifact,
    set_terminated). Returns their run ids."""
    from mlflow.entities import Metric, Param, RunTag

    from lwh.tracking.store import open_store

    client = open_store(uri)
    exp_ids = _experiments(client, [r.experiment for r in runs], artifact_root)
    ids = []
    for r in runs:
        run = client.create_run(exp_ids[r.experiment], start_time=r.start_time, run_name=r.name or None)
        rid = run.info.run_id
        ps = [Param(k, _text(v)) for k, v in r.params.items()]
        tags = [RunTag(k, v) for k, v in r.tags.items()]
        ms = [
            Metric(k, float(v), r.start_time + int(s), int(s)) for k, pts in r.metrics.items() for s, v in pts
        ]
        # log_batch takes at most 1000 metrics, 100 params and 100 tags.
        batches = max(-(-len(ms) // 1000), -(-len(ps) // 100), -(-len(tags) // 100), 1)
        for b in range(batches):
            client.log_batch(
                rid,
                metrics=ms[b * 1000 : (b + 1) * 1000],
                params=ps[b * 100 : (b + 1) * 100],
                tags=tags[b * 100 : (b + 1) * 100],
            )
        if r.trajectories is not None:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "final_trajectories.npz"
                np.savez_compressed(path, **r.trajectories)
                client.log_artifact(rid, str(path), "evaluation")
        if r.status != "RUNNING":
            client.set_terminated(rid, r.status, end_time=r.start_time + 3_600_000)
        ids.append(rid)
    return ids


def write_sql(path: Path, runs: Sequence[SynthRun], artifact_root: Path) -> list[str]:
    """Write ``runs`` straight into an existing store's tables (``lwh.tracking.bulk``;
    experiments through the client). Fast: a 100-run store in about a second."""
    from lwh.tracking.store import open_store

    exp_ids = _experiments(
        open_store(f"sqlite:///{path.resolve()}"), [r.experiment for r in runs], artifact_root
    )
    records = []
    for r in runs:
        record = BulkRun(
            experiment_id=str(exp_ids[r.experiment]),
            name=r.name,
            status=r.status,
            start_time=r.start_time,
            end_time=None if r.status == "RUNNING" else r.start_time + 3_600_000,
            artifact_uri="",
            params={k: _text(v) for k, v in r.params.items()},
            tags={"mlflow.runName": r.name, **r.tags} if r.name else dict(r.tags),
            metrics={k: [(int(st), float(v)) for st, v in pts] for k, pts in r.metrics.items()},
        )
        art = (artifact_root / r.experiment / record.run_id / "artifacts").resolve()
        record.artifact_uri = art.as_uri()
        if r.trajectories is not None:
            (art / "evaluation").mkdir(parents=True, exist_ok=True)
            np.savez_compressed(art / "evaluation" / "final_trajectories.npz", **r.trajectories)
        records.append(record)
    return insert_runs(path, records)
