"""Runs written straight into an sqlite store's tables, as MLflow's sqlite store keeps them:
a 100-run store in about a second, for synthetic test and benchmark stores (``analysis.
synthetic``). With :mod:`lwh.tracking.runs` (which reads them) the only code that knows
MLflow's schema."""

from __future__ import annotations

import math
import sqlite3
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

_RUN_SQL = """
INSERT INTO runs (run_uuid, name, source_type, source_name, entry_point_name, user_id, status, start_time,
                  end_time, source_version, lifecycle_stage, artifact_uri, experiment_id, deleted_time)
VALUES (?, ?, 'UNKNOWN', '', '', 'unknown', ?, ?, ?, '', 'active', ?, ?, NULL)
"""
_PARAM_SQL = "INSERT INTO params (key, value, run_uuid) VALUES (?, ?, ?)"
_TAG_SQL = "INSERT INTO tags (key, value, run_uuid) VALUES (?, ?, ?)"
_METRIC_SQL = "INSERT INTO metrics (key, value, timestamp, run_uuid, step, is_nan) VALUES (?, ?, ?, ?, ?, ?)"
_LATEST_SQL = (
    "INSERT INTO latest_metrics (key, value, timestamp, step, is_nan, run_uuid) VALUES (?, ?, ?, ?, ?, ?)"
)


@dataclass
class BulkRun:
    """One run to write: its experiment's id (the experiment exists), its record, and its
    metric histories ``{key: [(step, value), ...]}`` (timestamps: start time + step)."""

    experiment_id: str
    name: str
    status: str
    start_time: int
    end_time: int | None
    artifact_uri: str
    params: Mapping[str, str] = field(default_factory=dict)
    tags: Mapping[str, str] = field(default_factory=dict)
    metrics: Mapping[str, Sequence[tuple[int, float]]] = field(default_factory=dict)
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex)


def _value(v: float) -> float:
    return 0.0 if math.isnan(v) else float(v)


def insert_runs(path: Path, runs: Sequence[BulkRun]) -> list[str]:
    """Write ``runs`` into the sqlite store at ``path`` in one transaction; their run ids.
    A NaN is stored as MLflow stores it: value 0 with ``is_nan`` set."""
    con = sqlite3.connect(path)
    try:
        for r in runs:
            rid = r.run_id
            con.execute(
                _RUN_SQL,
                (rid, r.name, r.status, r.start_time, r.end_time, r.artifact_uri, int(r.experiment_id)),
            )
            con.executemany(_PARAM_SQL, [(k, v, rid) for k, v in r.params.items()])
            con.executemany(_TAG_SQL, [(k, v, rid) for k, v in r.tags.items()])
            rows = [
                (k, _value(v), r.start_time + int(s), rid, int(s), int(math.isnan(v)))
                for k, pts in r.metrics.items()
                for s, v in pts
            ]
            con.executemany(_METRIC_SQL, rows)
            latest = []
            for k, pts in r.metrics.items():
                s, v = max(pts)
                latest.append((k, _value(v), r.start_time + int(s), int(s), int(math.isnan(v)), rid))
            con.executemany(_LATEST_SQL, latest)
        con.commit()
    finally:
        con.close()
    return [r.run_id for r in runs]
