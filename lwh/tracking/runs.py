"""Reading runs out of an MLflow store: the one place that knows MLflow's sqlite schema.

Every reader goes through here: training's lookup of a run key's earlier runs
(:mod:`lwh.tracking.previous`), ``experiments status`` and ``adopt``, and the analysis
(``analysis.load``). An sqlite store (``sqlite:///relative.db``, ``sqlite:////abs.db`` or a
bare path to a ``.db`` file) is read directly with ``sqlite3``, read-only (a running sweep
may be writing to it), one query per table; any other URI (an MLflow server) goes through
:class:`mlflow.tracking.MlflowClient`, ``search_runs`` paged with page tokens.
``via="client"`` sends an sqlite store through the client too (the tests compare both).

Runs come in MLflow's own order, newest start first, then by run id. Only active
experiments are read; MLflow is imported only on the client path, so reading an export or an
sqlite store does not pay for it.
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: ``view`` of :func:`iter_runs` -> the runs' lifecycle stages it reads.
VIEWS = {"active": ("active",), "deleted": ("deleted",), "all": ("active", "deleted")}
#: ``via`` of the readers.
VIAS = ("auto", "sqlite", "client")
#: The tag MLflow keeps a run's name in (read where the runs table has none).
_RUN_NAME_TAG = "mlflow.runName"


class UnknownExperimentError(LookupError):
    """An experiment asked for is not in the store (or the export)."""

    def __init__(self, missing: Sequence[str], available: Sequence[str], where: str):
        self.missing, self.available, self.where = list(missing), sorted(available), where
        super().__init__(
            f"no experiment named {', '.join(map(repr, self.missing))} in {where}; "
            f"experiments there: {', '.join(self.available) or '(none)'}"
        )


@dataclass(frozen=True)
class StoredRun:
    """One run as a store holds it.

    Attributes:
        run_id: MLflow's run id.
        experiment: the name of its experiment.
        name: the run's name (its ``mlflow.runName`` tag where the runs table has none;
            None if neither has one).
        status: RUNNING, SCHEDULED, FINISHED, FAILED or KILLED.
        start_time: unix time of its start in ms (None if not recorded).
        end_time: unix time of its end in ms (None while it runs).
        artifact_uri: where its artifacts are.
        params: every param (empty when read with ``params=False``).
        tags: every tag, MLflow's ``mlflow.*`` ones included.
        metrics: each metric's latest value (the one of its highest step).
    """

    run_id: str
    experiment: str
    name: str | None
    status: str
    start_time: int | None
    end_time: int | None
    artifact_uri: str
    params: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)


#: Columns of :attr:`RunTables.runs`.
RUN_TABLE_COLUMNS = ("experiment", "run_id", "run_name", "status", "start_time", "end_time", "artifact_uri")
#: Columns of :attr:`RunTables.metrics`.
METRIC_TABLE_COLUMNS = ("run_id", "metric", "step", "value", "timestamp")


@dataclass
class RunTables:
    """The active runs of some experiments with their params, tags and full metric
    histories, as rows (what ``analysis.load`` makes its tables of).

    Attributes:
        runs: ``RUN_TABLE_COLUMNS`` per run.
        params: ``(run_id, key, value)`` per param.
        tags: ``(run_id, key, value)`` per tag.
        metrics: ``METRIC_TABLE_COLUMNS`` per logged point (NaN where a NaN was logged),
            in no particular order.
    """

    runs: list[tuple[Any, ...]]
    params: list[tuple[str, str, str]]
    tags: list[tuple[str, str, str]]
    metrics: list[tuple[Any, ...]]


# -- the store ----------------------------------------------------------------------------------


def sqlite_path(uri: str) -> Path | None:
    """The file of an sqlite store (SQLAlchemy's form: ``sqlite:///rel`` or ``sqlite:////abs``;
    a bare path ending in .db or .sqlite also counts), else None."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///") :])
    if "://" not in uri and uri.endswith((".db", ".sqlite")):
        return Path(uri)
    return None


def client_for(uri: str) -> Any:
    """An :class:`mlflow.tracking.MlflowClient` for ``uri`` (a bare ``.db`` path as sqlite)."""
    from lwh.tracking.store import open_store

    path = sqlite_path(uri)
    return open_store(f"sqlite:///{path}" if path is not None else uri)


def connect_readonly(path: Path) -> sqlite3.Connection:
    """A read-only connection to the sqlite store at ``path``.

    Raises:
        FileNotFoundError: there is no file at ``path``.
    """
    if not path.is_file():
        raise FileNotFoundError(f"no MLflow store at {path}")
    return sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True, timeout=30)


def _direct(uri: str, via: str) -> Path | None:
    """The sqlite file to read directly, or None to go through the client."""
    if via not in VIAS:
        raise ValueError(f"via={via!r}: must be one of {', '.join(VIAS)}")
    path = sqlite_path(uri)
    if via == "sqlite" and path is None:
        raise ValueError(f"{uri!r} is not an sqlite store")
    return path if via in ("auto", "sqlite") else None


_EXPERIMENTS_SQL = "SELECT name FROM experiments WHERE lifecycle_stage = 'active'"


def list_experiments(uri: str, via: str = "auto") -> list[str]:
    """Names of the active experiments in the store, sorted."""
    path = _direct(uri, via)
    if path is not None:
        con = connect_readonly(path)
        try:
            return sorted(r[0] for r in con.execute(_EXPERIMENTS_SQL))
        finally:
            con.close()
    from mlflow.entities import ViewType

    client = client_for(uri)
    names, token = [], None
    while True:
        page = client.search_experiments(view_type=ViewType.ACTIVE_ONLY, max_results=1000, page_token=token)
        names += [e.name for e in page]
        token = page.token
        if not token:
            return sorted(names)


# -- runs, one record each ------------------------------------------------------------------------


def iter_runs(
    uri: str,
    experiments: Sequence[str],
    *,
    tags: Mapping[str, str] | None = None,
    view: str = "active",
    params: bool = True,
    via: str = "auto",
    page_size: int = 1000,
) -> Iterator[StoredRun]:
    """The runs of ``experiments`` (newest start first, then by run id), each with its params,
    tags and latest metrics. The arguments and the experiments are checked at the call; on
    the client path the pages are then fetched as the runs are iterated.

    Args:
        uri: tracking URI (an sqlite store or an MLflow server).
        experiments: experiment names; one that is not an active experiment of the store
            raises :class:`UnknownExperimentError` (which lists those that are).
        tags: only runs with each of these tags at exactly this value.
        view: ``"active"`` runs, ``"deleted"`` (soft-deleted) ones, or ``"all"``.
        params: False leaves :attr:`StoredRun.params` empty (saves reading them).
        via: ``"auto"`` (sqlite directly, else the client), ``"sqlite"`` or ``"client"``.
        page_size: runs per ``search_runs`` page (client path).

    Raises:
        FileNotFoundError: an sqlite store's file does not exist (it is not created).
        ValueError: a bad ``view``, ``via`` or ``page_size``.
    """
    if view not in VIEWS:
        raise ValueError(f"view={view!r}: must be one of {', '.join(VIEWS)}")
    if page_size < 1:
        raise ValueError(f"page_size={page_size}: must be at least 1")
    path = _direct(uri, via)
    if path is not None:
        return iter(_sqlite_runs(path, experiments, dict(tags or {}), VIEWS[view], params))
    return _client_runs(uri, experiments, dict(tags or {}), view, params, page_size)


def read_tables(
    uri: str,
    experiments: Sequence[str],
    metrics: Sequence[str] | None = None,
    *,
    via: str = "auto",
    page_size: int = 1000,
    threads: int = 8,
) -> RunTables:
    """The active runs of ``experiments`` with params, tags and every point of their metric
    histories: on sqlite one query per table, on the client path the runs paged and the
    histories fetched per run and key, ``threads`` at a time.

    Args:
        metrics: metric-name prefixes to read (``("eval/",)``); None reads every metric.

    Raises:
        UnknownExperimentError: an experiment that is not an active one of the store.
        FileNotFoundError: an sqlite store's file does not exist.
    """
    path = _direct(uri, via)
    if path is not None:
        return _sqlite_tables(path, experiments, metrics)
    return _client_tables(uri, experiments, metrics, page_size, threads)


# -- sqlite, read directly --------------------------------------------------------------------------

_RUNS_SQL = """
SELECT e.name, r.run_uuid,
       COALESCE(
           NULLIF(r.name, ''),
           (SELECT n.value FROM tags n WHERE n.run_uuid = r.run_uuid AND n.key = ?),
           r.name
       ),
       r.status, r.start_time, r.end_time, r.artifact_uri
FROM runs r JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE {where}
ORDER BY r.start_time DESC, r.run_uuid
"""
_CHILD_SQL = """
SELECT x.run_uuid, x.key, x.value FROM {table} x
JOIN runs r ON r.run_uuid = x.run_uuid JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE {where}
"""
_LATEST_SQL = """
SELECT x.run_uuid, x.key, x.value, x.is_nan FROM latest_metrics x
JOIN runs r ON r.run_uuid = x.run_uuid JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE {where}
"""
_HISTORY_SQL = """
SELECT x.run_uuid, x.key, x.step, CASE WHEN x.is_nan THEN NULL ELSE x.value END, x.timestamp
FROM metrics x
JOIN runs r ON r.run_uuid = x.run_uuid JOIN experiments e ON e.experiment_id = r.experiment_id
WHERE {where} {keys}
"""


def _where(experiments: Sequence[str], stages: Sequence[str], tags: Mapping[str, str]) -> tuple[str, tuple]:
    """The runs of ``experiments`` (active ones) in ``stages`` with ``tags``: a WHERE clause
    over ``runs r JOIN experiments e`` and its arguments."""
    clause = (
        f"e.name IN ({','.join('?' * len(experiments))}) AND e.lifecycle_stage = 'active' "
        f"AND r.lifecycle_stage IN ({','.join('?' * len(stages))})"
    )
    args: tuple = (*experiments, *stages)
    for key, value in tags.items():
        clause += (
            " AND EXISTS (SELECT 1 FROM tags f WHERE f.run_uuid = r.run_uuid AND f.key = ? AND f.value = ?)"
        )
        args += (key, value)
    return clause, args


def _check_experiments(con: sqlite3.Connection, experiments: Sequence[str], path: Path) -> None:
    available = [r[0] for r in con.execute(_EXPERIMENTS_SQL)]
    missing = [e for e in experiments if e not in available]
    if missing:
        raise UnknownExperimentError(missing, available, f"sqlite:///{path}")


def _sqlite_runs(
    path: Path, experiments: Sequence[str], tags: dict[str, str], stages: Sequence[str], with_params: bool
) -> list[StoredRun]:
    con = connect_readonly(path)
    try:
        _check_experiments(con, experiments, path)
        where, args = _where(experiments, stages, tags)
        rows = con.execute(_RUNS_SQL.format(where=where), (_RUN_NAME_TAG, *args)).fetchall()
        children: dict[str, dict[str, dict]] = {r[1]: {"params": {}, "tags": {}, "metrics": {}} for r in rows}
        tables = ("params", "tags") if with_params else ("tags",)
        for table in tables:
            for rid, key, value in con.execute(_CHILD_SQL.format(table=table, where=where), args):
                children[rid][table][key] = value
        for rid, key, value, is_nan in con.execute(_LATEST_SQL.format(where=where), args):
            children[rid]["metrics"][key] = math.nan if is_nan else float(value)
    finally:
        con.close()
    return [
        StoredRun(rid, experiment, name, status, start, end, artifact_uri, **children[rid])
        for experiment, rid, name, status, start, end, artifact_uri in rows
    ]


def _sqlite_tables(path: Path, experiments: Sequence[str], metrics: Sequence[str] | None) -> RunTables:
    con = connect_readonly(path)
    try:
        _check_experiments(con, experiments, path)
        where, args = _where(experiments, VIEWS["active"], {})
        runs = con.execute(_RUNS_SQL.format(where=where), (_RUN_NAME_TAG, *args)).fetchall()
        params = con.execute(_CHILD_SQL.format(table="params", where=where), args).fetchall()
        tags = con.execute(_CHILD_SQL.format(table="tags", where=where), args).fetchall()
        keys, key_args = "", ()
        if metrics is not None:
            # substr, not LIKE: '_' would be a wildcard there.
            keys = (
                "AND (" + " OR ".join("substr(x.key, 1, ?) = ?" for _ in metrics) + ")"
                if metrics
                else "AND 0"
            )
            key_args = tuple(a for p in metrics for a in (len(p), p))
        points = con.execute(_HISTORY_SQL.format(where=where, keys=keys), args + key_args).fetchall()
    finally:
        con.close()
    return RunTables(runs, params, tags, points)


# -- any store, through the client -----------------------------------------------------------------


def _experiment_ids(client: Any, uri: str, experiments: Sequence[str]) -> dict[str, str]:
    """Experiment id -> name of ``experiments``, each an active experiment of the store."""
    found = {name: client.get_experiment_by_name(name) for name in experiments}
    missing = [n for n, e in found.items() if e is None or e.lifecycle_stage != "active"]
    if missing:
        raise UnknownExperimentError(missing, list_experiments(uri, via="client"), uri)
    return {e.experiment_id: n for n, e in found.items()}


def _filter_string(tags: Mapping[str, str]) -> str:
    """``tags`` as a search filter; a value with a quote is left to the check after the
    search (MLflow's filter grammar has no escape for it)."""
    return " AND ".join(f"tags.`{k}` = '{v}'" for k, v in tags.items() if "'" not in v and "`" not in k)


def _search(
    client: Any, ids: Sequence[str], tags: Mapping[str, str], view: str, page_size: int
) -> Iterator[Any]:
    """The MLflow runs of ``ids`` with ``tags``, every page."""
    from mlflow.entities import ViewType

    run_view = {"active": ViewType.ACTIVE_ONLY, "deleted": ViewType.DELETED_ONLY, "all": ViewType.ALL}[view]
    token = None
    while True:
        page = client.search_runs(
            list(ids),
            filter_string=_filter_string(tags),
            run_view_type=run_view,
            max_results=page_size,
            page_token=token,
        )
        for run in page:
            if all(run.data.tags.get(k) == v for k, v in tags.items()):
                yield run
        token = page.token
        if not token:
            return


def _record(run: Any, experiment: str, with_params: bool) -> StoredRun:
    return StoredRun(
        run_id=run.info.run_id,
        experiment=experiment,
        name=run.info.run_name,
        status=run.info.status,
        start_time=run.info.start_time,
        end_time=run.info.end_time,
        artifact_uri=run.info.artifact_uri,
        params=dict(run.data.params) if with_params else {},
        tags=dict(run.data.tags),
        metrics={k: float(v) for k, v in run.data.metrics.items()},
    )


def _client_runs(
    uri: str, experiments: Sequence[str], tags: dict[str, str], view: str, with_params: bool, page_size: int
) -> Iterator[StoredRun]:
    client = client_for(uri)
    name_of = _experiment_ids(client, uri, experiments)  # checked now, before the first page
    return (
        _record(run, name_of[run.info.experiment_id], with_params)
        for run in _search(client, list(name_of), tags, view, page_size)
    )


def _client_tables(
    uri: str, experiments: Sequence[str], metrics: Sequence[str] | None, page_size: int, threads: int
) -> RunTables:
    from concurrent.futures import ThreadPoolExecutor

    client = client_for(uri)
    name_of = _experiment_ids(client, uri, experiments)
    found = [
        _record(r, name_of[r.info.experiment_id], True)
        for r in _search(client, list(name_of), {}, "active", page_size)
    ]
    wanted = [
        (r.run_id, key)
        for r in found
        for key in r.metrics  # the run's latest metrics name every key it logged
        if metrics is None or key.startswith(tuple(metrics))
    ]

    def history(item: tuple[str, str]) -> list[tuple[str, str, int, float, int]]:
        rid, key = item
        return [(rid, key, m.step, m.value, m.timestamp) for m in client.get_metric_history(rid, key)]

    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        points = [row for chunk in pool.map(history, wanted) for row in chunk]
    return RunTables(
        runs=[
            (r.experiment, r.run_id, r.name, r.status, r.start_time, r.end_time, r.artifact_uri)
            for r in found
        ],
        params=[(r.run_id, k, v) for r in found for k, v in r.params.items()],
        tags=[(r.run_id, k, v) for r in found for k, v in r.tags.items()],
        metrics=points,
    )
