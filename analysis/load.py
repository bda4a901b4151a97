"""Load: the runs of MLflow experiments -> a :class:`Dataset` of tidy tables.

Params and metric names are the interface (README, "Tracking"); nothing here imports
``lwh.algos``. An sqlite store (``sqlite:///relative.db``, ``sqlite:////abs.db`` or a bare path
to a ``.db`` file) is read directly with ``sqlite3``, read-only, one query per table; any other
URI (an MLflow server) goes through :class:`mlflow.tracking.MlflowClient`: ``search_runs``
paged with page tokens, metric histories fetched per run and key in a thread pool.
``via="client"`` sends an sqlite store through the client too (the tests compare both).

Metric histories are de-duplicated per (run, metric, step), the last logged value winning (a
resumed run may have written a step twice). :func:`on_grid` puts curves on a common grid.
"""

from __future__ import annotations

import json
import os
import sqlite3
import tempfile
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np
import pandas as pd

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


class UnknownExperimentError(LookupError):
    """An experiment asked for is not in the store (or the export)."""

    def __init__(self, missing: Sequence[str], available: Sequence[str], where: str):
        self.missing, self.available, self.where = list(missing), sorted(available), where
        super().__init__(
            f"no experiment named {', '.join(map(repr, self.missing))} in {where}; "
            f"experiments there: {', '.join(self.available) or '(none)'}"
        )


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


def default_uri() -> str:
    """``$MLFLOW_TRACKING_URI``, else ./mlflow.db (run.py's default store)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path('mlflow.db').resolve()}"


def sqlite_path(uri: str) -> Path | None:
    """The file of an sqlite store (SQLAlchemy's form: ``sqlite:///rel`` or ``sqlite:////abs``;
    a bare path ending in .db also counts), else None."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///") :])
    if "://" not in uri and uri.endswith((".db", ".sqlite")):
        return Path(uri)
    return None


def list_experiments(uri: str) -> list[str]:
    """Names of the active experiments in the store."""
    path = sqlite_path(uri)
    if path is not None:
        con = _connect(path)
        try:
            return sorted(r[0] for r in con.execute(_EXPERIMENTS_SQL))
        finally:
            con.close()
    from mlflow.entities import ViewType

    client = _client(uri)
    names, token = [], None
    while True:
        page = client.search_experiments(view_type=ViewType.ACTIVE_ONLY, max_results=1000, page_token=token)
        names += [e.name for e in page]
        token = page.token
        if not token:
            return sorted(names)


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
    path = sqlite_path(uri)
    if via == "sqlite" or (via == "auto" and path is not None):
        if path is None:
            raise ValueError(f"{uri!r} is not an sqlite store")
        runs, params, tags, metric_rows = _read_sqlite(path, experiments, metrics)
    else:
        runs, params, tags, metric_rows = _read_client(uri, experiments, metrics, page_size, threads)
    return assemble(runs, params, tags, metric_rows, {"tracking_uri": uri, "experiments": list(experiments)})


#: Columns of the raw runs table that :func:`assemble` takes.
RAW_RUN_COLUMNS = ["experiment", "run_id", "run_name", "status", "start_time", "end_time", "artifact_uri"]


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
    runs["git_commit"] = runs["run_id"].map(wide_t.get("git.commit", {}))
    runs["run_dir"] = runs["run_id"].map(wide_t.get("run_dir", {}))
    runs["sweep_cell"] = runs["run_id"].map(wide_t.get("lwh.cell", {}))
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


# -- sqlite, read directly --------------------------------------------------------------------

_EXPERIMENTS_SQL = "SELECT name FROM experiments WHERE lifecycle_stage = 'active'"
_RUNS_SQL = """
SELECT e.name AS experiment, r.run_uuid AS run_id, r.name AS run_name, r.status, r.start_time,
       r.end_time, r.artifact_uri
FROM runs r JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE e.name IN ({names}) AND e.lifecycle_stage = 'active' AND r.lifecycle_stage = 'active'
"""
_CHILD_SQL = """
SELECT x.run_uuid AS run_id, x.key, x.value FROM {table} x
JOIN runs r ON r.run_uuid = x.run_uuid JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE e.name IN ({names}) AND e.lifecycle_stage = 'active' AND r.lifecycle_stage = 'active'
"""
_METRICS_SQL = """
SELECT m.run_uuid AS run_id, m.key AS metric, m.step, m.value, m.is_nan, m.timestamp FROM metrics m
JOIN runs r ON r.run_uuid = m.run_uuid JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE e.name IN ({names}) AND e.lifecycle_stage = 'active' AND r.lifecycle_stage = 'active' {keys}
"""


def _connect(path: Path) -> sqlite3.Connection:
    if not path.is_file():
        raise FileNotFoundError(f"no MLflow store at {path}")
    # Read-only: the analysis never writes to a store (a running sweep may be writing to it).
    return sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True, timeout=30)


def _read_sqlite(
    path: Path, experiments: Sequence[str], metrics: Sequence[str] | None
) -> tuple[pd.DataFrame, ...]:
    con = _connect(path)
    try:
        available = [r[0] for r in con.execute(_EXPERIMENTS_SQL)]
        missing = [e for e in experiments if e not in available]
        if missing:
            raise UnknownExperimentError(missing, available, f"sqlite:///{path}")
        names = ",".join("?" * len(experiments))
        args = tuple(experiments)
        runs = pd.read_sql_query(_RUNS_SQL.format(names=names), con, params=args)
        params = pd.read_sql_query(_CHILD_SQL.format(table="params", names=names), con, params=args)
        tags = pd.read_sql_query(_CHILD_SQL.format(table="tags", names=names), con, params=args)
        keys, key_args = "", ()
        if metrics is not None:
            # substr, not LIKE: '_' would be a wildcard there.
            keys = (
                "AND (" + " OR ".join("substr(m.key, 1, ?) = ?" for _ in metrics) + ")"
                if metrics
                else "AND 0"
            )
            key_args = tuple(a for p in metrics for a in (len(p), p))
        rows = con.execute(_METRICS_SQL.format(names=names, keys=keys), args + key_args).fetchall()
    finally:
        con.close()
    m = pd.DataFrame(rows, columns=["run_id", "metric", "step", "value", "is_nan", "timestamp"])
    m["value"] = m["value"].astype(float).where(m["is_nan"].astype(bool) == 0, np.nan)
    return runs, params, tags, m.drop(columns="is_nan")


# -- any store, through the client ------------------------------------------------------------


def _client(uri: str) -> Any:
    from mlflow.tracking import MlflowClient

    path = sqlite_path(uri)
    return MlflowClient(tracking_uri=f"sqlite:///{path}" if path is not None else uri)


def _read_client(
    uri: str, experiments: Sequence[str], metrics: Sequence[str] | None, page_size: int, threads: int
) -> tuple[pd.DataFrame, ...]:
    from mlflow.entities import ViewType

    client = _client(uri)
    exps = {name: client.get_experiment_by_name(name) for name in experiments}
    missing = [n for n, e in exps.items() if e is None or e.lifecycle_stage != "active"]
    if missing:
        raise UnknownExperimentError(missing, list_experiments(uri), uri)
    name_of = {e.experiment_id: n for n, e in exps.items()}
    found, token = [], None
    while True:  # search_runs caps a page (max_results): follow the page tokens
        page = client.search_runs(
            list(name_of), run_view_type=ViewType.ACTIVE_ONLY, max_results=page_size, page_token=token
        )
        found += list(page)
        token = page.token
        if not token:
            break
    runs = pd.DataFrame(
        [
            {
                "experiment": name_of[r.info.experiment_id],
                "run_id": r.info.run_id,
                "run_name": r.info.run_name,
                "status": r.info.status,
                "start_time": r.info.start_time,
                "end_time": r.info.end_time,
                "artifact_uri": r.info.artifact_uri,
            }
            for r in found
        ],
        columns=RAW_RUN_COLUMNS,
    )
    params = _kv([(r.info.run_id, k, v) for r in found for k, v in r.data.params.items()])
    tags = _kv([(r.info.run_id, k, v) for r in found for k, v in r.data.tags.items()])
    wanted = [
        (r.info.run_id, key)
        for r in found
        for key in r.data.metrics  # the run's latest metrics name every key it logged
        if metrics is None or key.startswith(tuple(metrics))
    ]

    def history(item: tuple[str, str]) -> list[tuple[str, str, int, float, int]]:
        rid, key = item
        return [(rid, key, m.step, m.value, m.timestamp) for m in client.get_metric_history(rid, key)]

    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        rows = [row for chunk in pool.map(history, wanted) for row in chunk]
    m = pd.DataFrame(rows, columns=["run_id", "metric", "step", "value", "timestamp"])
    return runs, params, tags, m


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
                got = _client(tracking_uri).download_artifacts(run_id, TRAJECTORY_ARTIFACT, tmp)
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
