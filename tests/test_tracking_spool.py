"""Points that wait for the tracking store are spooled to the run directory: a process killed
during an outage loses none, and its resume writes each of them once."""

from __future__ import annotations

import logging

import pytest
from mlflow.entities import Metric
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import TEMPORARILY_UNAVAILABLE
from mlflow.tracking import MlflowClient

import lwh.tracking.mlflow_tracker as mt
import lwh.tracking.outage as outage
import lwh.tracking.store as store
from lwh.tracking.mlflow_tracker import MlflowTracker
from lwh.tracking.spool import MetricSpool, spool_path
from lwh.tracking.store import prepare_store
from lwh.tracking.tags import RUN_DIR_TAG

LOGGER = "lwh.tracking"  # the tracker and its outage writer (lwh.tracking.outage) log under it


class _Down:
    """Wraps an MlflowClient; every ``log_batch`` fails as a locked database while ``down``."""

    def __init__(self, client: MlflowClient):
        self.client, self.down = client, False

    def log_batch(self, *args, **kwargs):
        if self.down:
            raise MlflowException("database is locked", error_code=TEMPORARILY_UNAVAILABLE)
        return self.client.log_batch(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.client, name)


@pytest.fixture
def uri(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "WRITE_BACKOFF_S", 0.0)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    prepare_store(uri, "lwh", tmp_path / "mlruns")
    return uri


def _tracker(uri: str, run_dir, resume: str | None = None, retry_every_s: float = 0.0) -> MlflowTracker:
    tags = {RUN_DIR_TAG: str(run_dir)}
    return MlflowTracker(uri, "lwh", run_dir.parent / "mlruns", "spooled", tags, resume, 0.0, retry_every_s)


def _history(uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key))


def test_no_spool_is_written_while_the_store_answers(uri, tmp_path):
    run_dir = tmp_path / "run"
    tracker = _tracker(uri, run_dir)
    for step in range(20):
        tracker.log_metrics({"a": step}, step)
    tracker.close()
    assert not run_dir.exists()  # not even the directory: nothing was written there
    assert _history(uri, tracker.run_id, "a") == [(s, float(s)) for s in range(20)]


def test_a_run_killed_during_an_outage_loses_no_point_and_its_resume_writes_each_once(uri, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    run_dir = tmp_path / "run"
    first = _tracker(uri, run_dir)
    client = first.client = _Down(first.client)
    for step in range(10):
        first.log_metrics({"a": step, "b": -step}, step)  # written at once (flush_every_s=0)
    client.down = True
    for step in range(10, 30):  # the outage: a checkpoint at step 24, then killed at 29
        first.log_metrics({"a": step, "b": -step}, step)
    spool = spool_path(run_dir, first.run_id)
    assert spool.is_file()
    assert len(MetricSpool(spool).read({})) == 40  # steps 10-29 of both keys, on disk
    assert _history(uri, first.run_id, "a") == [(s, float(s)) for s in range(10)]
    run_id = first.run_id
    del first  # killed: no close, the memory gone

    # Resumed from the checkpoint at step 24 once the store answers: the replayed steps 25-29
    # (and 24) are known from the spool and not logged twice; 30-39 are new.
    second = _tracker(uri, run_dir, resume=run_id)
    assert [r.getMessage() for r in caplog.records if "spooled in" in r.getMessage()] == [
        f"spooled: 40 metric points spooled in {spool} during an earlier outage are written now"
    ]
    assert not spool.exists()  # written, so removed
    for step in range(24, 40):
        second.log_metrics({"a": step, "b": -step}, step)
    second.close()
    assert _history(uri, second.run_id, "a") == [(s, float(s)) for s in range(40)]
    assert _history(uri, second.run_id, "b") == [(s, float(-s)) for s in range(40)]


def test_points_written_before_the_kill_are_not_written_again_from_the_spool(uri, tmp_path):
    run_dir = tmp_path / "run"
    first = _tracker(uri, run_dir)
    client = first.client = _Down(first.client)
    client.down = True
    for step in range(10):
        first.log_metrics({"a": step}, step)
    client.down = False
    outage.STORES[uri].retry_at = 0.0
    first.log_metrics({"a": 10}, 10)  # the store answers: 0-10 written; killed before the spool went
    spool = spool_path(run_dir, first.run_id)
    spool.parent.mkdir(exist_ok=True)
    MetricSpool(spool).append([Metric("a", float(s), 0, s) for s in range(5)])  # as a kill leaves it
    with open(spool, "a") as f:
        f.write('["a", 11.0, 0, ')  # a line cut short by the kill
    second = _tracker(uri, run_dir, resume=first.run_id)
    second.close()
    assert _history(uri, first.run_id, "a") == [(s, float(s)) for s in range(11)]
    assert not spool.exists()


def test_a_long_outage_keeps_the_oldest_on_disk_and_writes_all_of_them(uri, tmp_path, caplog, monkeypatch):
    monkeypatch.setattr(mt, "MAX_BUFFERED_POINTS", 30)
    run_dir = tmp_path / "run"
    tracker = _tracker(uri, run_dir, retry_every_s=60.0)  # no retry before close
    client = tracker.client = _Down(tracker.client)
    tracker.log_metrics({"a": 0.0}, 0)
    client.down = True
    for step in range(1, 81):
        tracker.log_metrics({"a": float(step)}, step)
    assert len(tracker._buffer) == 30  # the memory holds the newest only
    assert len([r for r in caplog.records if "are kept in" in r.getMessage()]) == 1
    assert not [r for r in caplog.records if "dropping the oldest" in r.getMessage()]
    client.down = False
    tracker.close()
    assert _history(uri, tracker.run_id, "a") == [(s, float(s)) for s in range(81)]
    tags = MlflowClient(uri).get_run(tracker.run_id).data.tags
    assert "tracking.dropped_points" not in tags
    assert not spool_path(run_dir, tracker.run_id).exists()


def test_a_spool_of_another_run_in_the_same_directory_is_left_alone(uri, tmp_path):
    run_dir = tmp_path / "run"
    other = spool_path(run_dir, "0" * 32)
    run_dir.mkdir()
    MetricSpool(other).append([Metric("a", 99.0, 0, 0)])
    tracker = _tracker(uri, run_dir)  # a new run, not a resume of that one
    tracker.log_metrics({"a": 1.0}, 0)
    tracker.close()
    assert _history(uri, tracker.run_id, "a") == [(0, 1.0)]
    assert other.is_file()
