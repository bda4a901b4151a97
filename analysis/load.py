"""Load: the runs of MLflow experiments -> a :class:`Dataset` of tidy tables.

Params and metric names are the interface (README, "Tracking"); nothing here imports
``lwh.algos``. The store is read by :func:`lwh.tracking.runs.read_tables`: an sqlite store
(``sqlite:///relative.db``, ``sqlite:////abs.db`` or a bare path to a ``.db`` file) directly,
read-only, one query per table; any other URI (an MLflow server) through
:class:`mlflow.tracking.MlflowClient`: ``search_runs`` paged with page tokens, metric
histories fetched per run and key in a thread pool. ``via="client"`` sends an sqlite store
through the client too (the tests compare both).

Metric histories are de-duplicated per (run, metric, step), the last logged value winning (a
resumed run may have written a step twice). :func:`on_grid` puts curves on a common grid.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np
import pandas as pd

from lwh.tracking.runs import METRIC_TABLE_COLUMNS, RUN_TABLE_COLUMNS, client_for, read_tables
from lwh.tracking.runs import UnknownExperimentError as UnknownExperimentError
from lwh.tracking.runs import list_experiments as list_experiments
from lwh.tracking.runs import sqlite_path as sqlite_path
from lwh.tracking.tags import CELL_TAG, GIT_COMMIT_TAG, RUN_DIR_TAG

#: Config columns of every run: column -> the param it is read from. A param a run lacks
#: (DDPGfD has no ``algo.update``) leaves "-" in a text column and NA in a numeric one.
CONFIG = {
    "algo": "algo",
    "prior": "prior",
    "sigma_h": "sigma_h",
    "beta": "beta",
    "seed": "seed",
    "reward": "reward",
    "env": "env",
    "update": "algo.update",
    "budget": "train.total_steps",
}
#: Columns of :attr:`Dataset.runs`, one row per run.
RUN_COLUMNS = [
    "experiment",
    "run_id",
    "run_name",
    "status",
    "start_time",
    "end_time",
    *CONFIG,
    "eval_every",
    "log_every",
    "git_commit",
    "run_dir",
    "artifact_uri",
    "sweep_cell",
]
_TEXT = ["experiment", "run_id", "run_name", "status", "algo", "prior", "reward", "env", "update"]
_TEXT += ["git_commit", "run_dir", "artifact_uri", "sweep_cell"]
_INT = ["start_time", "end_time", "seed", "budget", "eval_every", "log_every"]
_FLOAT = ["sigma_h", "beta"]
#: Columns of the tidy frame (:attr:`Dataset.frame`), one row per run x metric x step.
FRAME_COLUMNS = [
    "experiment",
    "run_id",
    "status",
    *(c for c in CONFIG),
    "git_commit",
    "metric",
    "step",
    "value",
]
MISSING = "-"
TRAJECTORY_ARTIFACT = "evaluation/final_trajectories.npz"
TRAJECTORY_COLUMNS = ["run_id", "episode", "t", "x", "y", "speed_mps", "success"]


class AnalysisError(RuntimeError):
    """The data cannot make what was asked (no runs to draw, an artifact not in an export)."""


@dataclass
class Dataset:
    """Everything the compute and plot steps read, as tidy tables.

    Attributes:
        runs: one row per run (``RUN_COLUMNS``), FAILED and KILLED runs included.
        params: every logged param, long: ``run_id, key, value`` (text).
        tags: every tag, long: ``run_id, key, value``.
        metrics: ``run_id, metric, step, value``, one row per logged point.
        source: where it came from (``tracking_uri`` or ``export``) and when.
        trajectories: ``TRAJECTORY_COLUMNS`` when the data came from an export; None when
            they are read from the store on demand (:meth:`trajectories_of`).
    """

    runs: pd.DataFrame
    params: pd.DataFrame
    tags: pd.DataFrame
    metrics: pd.DataFrame
    source: dict[str, Any] = field(default_factory=dict)
    trajectories: pd.DataFrame | None = None
    _frame: pd.DataFrame | None = field(default=None, repr=False)

    @property
    def frame(self) -> pd.DataFrame:
        """The tidy frame: one row per run x metric x step with the config alongside."""
        if self._frame is None:
            cols = [c for c in FRAME_COLUMNS if c in self.runs.columns]
            self._frame = self.metrics.merge(self.runs[cols], on="run_id", how="inner")[FRAME_COLUMNS]
        return self._frame

    @property
    def experiments(self) -> list[str]:
        return sorted(self.runs["experiment"].unique())

    def subset(self, run_ids: Iterable[str]) -> Dataset:
        """The same tables restricted to ``run_ids``."""
        keep = set(run_ids)

        def sel(df: pd.DataFrame | None) -> pd.DataFrame | None:
            return None if df is None else df[df["run_id"].isin(keep)].reset_index(drop=True)

        return Dataset(
            sel(self.runs),
            sel(self.params),
            sel(self.tags),
            sel(self.metrics),
            self.source,
            sel(self.trajectories),
        )

    def params_of(self, run_id: str) -> dict[str, str]:
        rows = self.params[self.params["run_id"] == run_id]
        return dict(zip(rows["key"], rows["value"], strict=True))

    def trajectories_of(self, run_ids: Sequence[str]) -> pd.DataFrame:
        """``TRAJECTORY_COLUMNS`` of the final evaluation's logged episodes of ``run_ids``
        (no rows for a run without the artifact)."""
        if self.trajectories is not None:
            return self.trajectories[self.trajectories["run_id"].isin(run_ids)].reset_index(drop=True)
        uri = self.source.get("tracking_uri", "")
        frames = []
        for rid in run_ids:
            row = self.runs[self.runs["run_id"] == rid].iloc[0]
            arrays = _read_trajectory_artifact(uri, rid, row["artifact_uri"], row["run_dir"])
            if arrays is not None:
                frames.append(trajectory_rows(rid, arrays))
        if not frames:
            return pd.DataFrame({c: [] for c in TRAJECTORY_COLUMNS})
        return pd.concat(frames, ignore_index=True)


# -- the store -----------------------------------------------------------------------------


def load(
    uri: str,
    experiments: Sequence[str],
    metrics: Sequence[str] | None = None,
    via: str = "auto",
    page_size: int = 1000,
    threads: int = 8,
) -> Dataset:
    """The active runs of ``experiments`` with their params, tags and metric histories.

    Args:
        uri: tracking URI (an sqlite store or an MLflow server).
        experiments: experiment names; one that does not exist raises
            :class:`UnknownExperimentError` (which lists those that do).
        metrics: metric-name prefixes to read (``("eval/",)``); None reads every metric.
        via: ``"auto"`` (sqlite directly, else the client), ``"sqlite"`` or ``"client"``.
        page_size: runs per ``search_runs`` page (client path).
        threads: concurrent metric-history requests (client path).
    """
    t = read_tables(uri, experiments, metrics, via=via, page_size=page_size, threads=threads)
    runs = pd.DataFrame(t.runs, columns=RAW_RUN_COLUMNS)
    m = pd.DataFrame(t.metrics, columns=list(METRIC_TABLE_COLUMNS))
    m["value"] = m["value"].astype(float)  # None where a NaN was logged
    source = {"tracking_uri": uri, "experiments": list(experiments)}
    return assemble(runs, _kv(t.params), _kv(t.tags), m, source)


#: Columns of the raw runs table that :func:`assemble` takes.
RAW_RUN_COLUMNS = list(RUN_TABLE_COLUMNS)


def empty_dataset(source: dict[str, Any]) -> Dataset:
    """A :class:`Dataset` with no runs (what an artifact is drawn from when nothing matches)."""
    kv = pd.DataFrame({"run_id": [], "key": [], "value": []})
    metrics = pd.DataFrame({"run_id": [], "metric": [], "step": [], "value": [], "timestamp": []})
    return assemble(pd.DataFrame({c: [] for c in RAW_RUN_COLUMNS}), kv, kv, metrics, source)


def assemble(
    runs: pd.DataFrame,
    params: pd.DataFrame,
    tags: pd.DataFrame,
    metric_rows: pd.DataFrame,
    source: dict[str, Any],
) -> Dataset:
    """A :class:`Dataset` from raw tables: ``runs`` (experiment, run_id, run_name, status,
    start_time, end_time, artifact_uri), long ``params`` and ``tags``, and ``metric_rows``
    (run_id, metric, step, value, timestamp)."""
    wide_p = _wide(params)
    wide_t = _wide(tags)
    runs = runs.copy()
    for col, key in CONFIG.items():
        runs[col] = runs["run_id"].map(wide_p.get(key, {}))
    runs["eval_every"] = runs["run_id"].map(wide_p.get("eval.every", {}))
    runs["log_every"] = runs["run_id"].map(wide_p.get("train.log_every", {}))
    runs["git_commit"] = runs["run_id"].map(wide_t.get(GIT_COMMIT_TAG, {}))
    runs["run_dir"] = runs["run_id"].map(wide_t.get(RUN_DIR_TAG, {}))
    runs["sweep_cell"] = runs["run_id"].map(wide_t.get(CELL_TAG, {}))
    runs = coerce_runs(runs)
    m = metric_rows.sort_values(["run_id", "metric", "step", "timestamp"], kind="stable")
    m = m.drop_duplicates(["run_id", "metric", "step"], keep="last")
    metrics_df = coerce_metrics(m[["run_id", "metric", "step", "value"]])
    runs = runs.sort_values(
        ["experiment", "algo", "prior", "seed", "start_time", "run_id"], ignore_index=True
    )
    return Dataset(runs, _long(params), _long(tags), metrics_df, {**source, "loaded_at": _now()})


def coerce_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """``RUN_COLUMNS`` with fixed dtypes, so that a store and an export give equal frames."""
    out = pd.DataFrame(index=runs.index)
    for col in RUN_COLUMNS:
        values = runs[col] if col in runs else pd.Series([None] * len(runs), index=runs.index, dtype=object)
        if col in _INT:
            out[col] = pd.to_numeric(values.replace({"None": None, "": None}), errors="coerce").astype(
                "Int64"
            )
        elif col in _FLOAT:
            out[col] = pd.to_numeric(values.replace({"None": None, "": None}), errors="coerce").astype(float)
        else:
            out[col] = values.astype(object).where(values.notna(), MISSING).astype(str)
    return out.reset_index(drop=True)


def coerce_metrics(metrics: pd.DataFrame) -> pd.DataFrame:
    out = pd.DataFrame(
        {
            "run_id": metrics["run_id"].astype(str),
            "metric": metrics["metric"].astype(str),
            "step": metrics["step"].astype("int64"),
            "value": metrics["value"].astype(float),
        }
    )
    return out.sort_values(["run_id", "metric", "step"], ignore_index=True)


def _long(df: pd.DataFrame) -> pd.DataFrame:
    out = df[["run_id", "key", "value"]].astype(str)
    return out.sort_values(["run_id", "key"], ignore_index=True)


def _wide(df: pd.DataFrame) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for rid, key, value in zip(df["run_id"], df["key"], df["value"], strict=True):
        out.setdefault(key, {})[rid] = value
    return out


def _now() -> str:
    return pd.Timestamp.now(tz="UTC").isoformat(timespec="seconds")


def _kv(rows: list[tuple[str, str, str]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["run_id", "key", "value"])


# -- trajectories -------------------------------------------------------------------------------


def trajectory_rows(run_id: str, arrays: dict[str, np.ndarray]) -> pd.DataFrame:
    """``TRAJECTORY_COLUMNS`` from the arrays of a ``final_trajectories.npz``: ``episode_<k>`` of
    shape (T + 1, 3) (x m, y m, speed m/s) and ``success`` of shape (K,)."""
    success = np.asarray(arrays.get("success", []), dtype=bool)
    frames = []
    for name in sorted((k for k in arrays if k.startswith("episode_")), key=lambda k: int(k.split("_")[1])):
        k = int(name.split("_")[1])
        traj = np.asarray(arrays[name], dtype=float)
        frames.append(
            pd.DataFrame(
                {
                    "run_id": run_id,
                    "episode": k,
                    "t": np.arange(len(traj)),
                    "x": traj[:, 0],
                    "y": traj[:, 1],
                    "speed_mps": traj[:, 2],
                    "success": bool(success[k]) if k < len(success) else False,
                }
            )
        )
    return (
        pd.concat(frames, ignore_index=True) if frames else pd.DataFrame({c: [] for c in TRAJECTORY_COLUMNS})
    )


def _local_path(uri: str) -> Path | None:
    parsed = urlparse(uri)
    if parsed.scheme == "file":
        return Path(unquote(parsed.path))
    if parsed.scheme == "" and uri:
        return Path(uri)
    return None


def _read_trajectory_artifact(
    tracking_uri: str, run_id: str, artifact_uri: str, run_dir: str
) -> dict[str, np.ndarray] | None:
    """The run's trajectories artifact: from a local artifact store, else downloaded through
    the client, else from the run directory (``run_dir`` tag); None if none of them has it."""
    candidates: list[Callable[[], Path | None]] = []
    local = _local_path(artifact_uri)
    if local is not None:
        candidates.append(lambda: local / TRAJECTORY_ARTIFACT)
    if run_dir and run_dir != MISSING:
        candidates.append(lambda: Path(run_dir) / "final_trajectories.npz")
    for candidate in candidates:
        path = candidate()
        if path is not None and path.is_file():
            with np.load(path) as data:
                return {k: data[k] for k in data.files}
    if local is None and tracking_uri:
        try:
            with tempfile.TemporaryDirectory() as tmp:
                got = client_for(tracking_uri).download_artifacts(run_id, TRAJECTORY_ARTIFACT, tmp)
                with np.load(got) as data:
                    return {k: data[k] for k in data.files}
        except Exception:  # no such artifact on the server: the caller says what is missing
            return None
    return None


# -- curves on a common grid ----------------------------------------------------------------------


def on_grid(ds: Dataset, metric: str, every: int | None = None) -> pd.DataFrame:
    """One metric of every run on a common step grid.

    Each logged step is snapped to the nearest multiple of the grid spacing (``every``, else
    the run's ``eval.every`` for ``eval/*`` metrics and ``train.log_every`` for the others,
    else the median gap between its logged steps): LwH evaluates at 500,160 and DDPGfD at
    500,000, and both land on 500,000. Two points on one grid point: the later one is kept.
    Grid points a run skipped between its first and last logged step are forward-filled
    (``filled`` is True there); nothing is filled past a run's last logged step, so a run
    still training simply ends early.

    Returns:
        ``run_id, step, value, filled``, sorted by run and step.
    """
    m = ds.metrics[ds.metrics["metric"] == metric]
    if m.empty:
        return pd.DataFrame({"run_id": [], "step": [], "value": [], "filled": []})
    spacing = ds.runs.set_index("run_id")["eval_every" if metric.startswith("eval/") else "log_every"]
    frames = []
    for rid, g in m.groupby("run_id", sort=True):
        steps = g["step"].to_numpy()
        gap = every or spacing.get(rid)
        if gap is None or pd.isna(gap) or int(gap) <= 0:
            gap = int(np.median(np.diff(steps))) if len(steps) > 1 else 1
        gap = int(gap)
        snapped = np.rint(steps / gap).astype(np.int64) * gap
        s = pd.Series(g["value"].to_numpy(), index=snapped)
        s = s[~s.index.duplicated(keep="last")]
        grid = np.arange(s.index.min(), s.index.max() + 1, gap, dtype=np.int64)
        full = s.reindex(grid)
        frames.append(
            pd.DataFrame(
                {
                    "run_id": rid,
                    "step": grid,
                    "value": full.ffill().to_numpy(),
                    "filled": full.isna().to_numpy(),
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def parse_mapping(text: str) -> dict[str, Any]:
    """A logged dict param (``env.overrides``: ``{}`` or ``{'num_cells': 10}``)."""
    import ast

    if text in ("", MISSING, "None", "{}"):
        return {}
    try:
        return dict(json.loads(text))
    except ValueError:
        return dict(ast.literal_eval(text))
