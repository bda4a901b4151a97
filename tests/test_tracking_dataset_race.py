"""Many processes log the same input dataset (name, digest) into one experiment at the same
instant. MLflow's get-or-create of a dataset row is not atomic: the losers of the race get a
UNIQUE-constraint error. Every run must keep going and every run must have its input."""

from __future__ import annotations

import logging
import multiprocessing
import time
import traceback
from pathlib import Path

import pytest
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import BAD_REQUEST
from mlflow.tracking import MlflowClient

from lwh.tracking.mlflow_tracker import DATASET_ATTEMPTS, MlflowTracker
from lwh.tracking.store import prepare_store
from lwh.tracking.tags import UNRECORDED_TAG

WORKERS = 8
ROUNDS = 3
DATASET = {
    "name": "demos-senavo",
    "digest": "0123456789abcdef",
    "source": "/tmp/demos.npz",
    "profile": {"transitions": 100},
    "context": "demonstrations",
}


def _worker(worker: int, uri: str, root: str, ready, barriers, results) -> None:
    try:
        import mlflow.store.tracking.sqlalchemy_store  # noqa: F401 - its import before the barrier

        ready.wait(timeout=120)
        for r in range(ROUNDS):
            # Each round is another experiment, so that its dataset row is new to all of them.
            tracker = MlflowTracker(
                uri, f"race{r}", Path(root) / "mlruns", f"w{worker}", {"worker": str(worker)}
            )
            barriers[r].wait(timeout=120)  # every process logs the dataset at the same moment
            tracker.log_dataset(**DATASET)
            tracker.log_metrics({"after": float(r)}, 0)  # the run goes on
            tracker.close()
        results.put((worker, None))
    except BaseException:
        results.put((worker, traceback.format_exc()))
        raise


@pytest.mark.e2e  # eight writer processes
def test_processes_logging_one_dataset_at_once_all_record_it(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    ctx = multiprocessing.get_context("spawn")
    ready, results = ctx.Event(), ctx.Queue()
    barriers = [ctx.Barrier(WORKERS) for _ in range(ROUNDS)]
    procs = [
        ctx.Process(target=_worker, args=(w, uri, str(tmp_path), ready, barriers, results))
        for w in range(WORKERS)
    ]
    t0 = time.monotonic()
    try:
        for p in procs:
            p.start()
        for r in range(ROUNDS):
            prepare_store(uri, f"race{r}", tmp_path / "mlruns")
        ready.set()
        reports = [results.get(timeout=max(1.0, 170 - (time.monotonic() - t0))) for _ in procs]
        for p in procs:
            p.join(timeout=30)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join()
    failures = [f"worker {w}:\n{err}" for w, err in reports if err]
    assert not failures, "\n".join(failures)
    client = MlflowClient(uri)
    for r in range(ROUNDS):
        runs = client.search_runs([client.get_experiment_by_name(f"race{r}").experiment_id])
        assert len(runs) == WORKERS
        for run in runs:
            assert run.info.status == "FINISHED"
            assert run.data.metrics == {"after": float(r)}
            assert [(d.dataset.name, d.dataset.digest) for d in run.inputs.dataset_inputs] == [
                (DATASET["name"], DATASET["digest"])
            ]
            assert [(t.key, t.value) for t in run.inputs.dataset_inputs[0].tags] == [
                ("mlflow.data.context", "demonstrations")
            ]
            assert UNRECORDED_TAG not in run.data.tags


class _Refusing:
    """A client whose ``log_inputs`` always fails as a lost race does; the rest is real."""

    def __init__(self, client: MlflowClient):
        self._client, self.calls = client, 0

    def log_inputs(self, *args, **kwargs):
        self.calls += 1
        raise MlflowException("(sqlite3.IntegrityError) UNIQUE constraint failed", error_code=BAD_REQUEST)

    def __getattr__(self, name):
        return getattr(self._client, name)


def test_a_dataset_that_cannot_be_recorded_is_a_warning_and_a_tag_not_an_error(tmp_path, caplog, monkeypatch):
    monkeypatch.setattr("lwh.tracking.mlflow_tracker.DATASET_BACKOFF_S", 0.0)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "lwh", tmp_path / "mlruns", "run", {})
    tracker.client = refusing = _Refusing(tracker.client)
    with caplog.at_level(logging.WARNING, logger="lwh.tracking.mlflow_tracker"):
        tracker.log_dataset(**DATASET)  # does not raise
    tracker.log_metrics({"after": 1.0}, 0)
    tracker.close()
    assert refusing.calls == DATASET_ATTEMPTS
    assert any("demos-senavo" in r.getMessage() and "not recorded" in r.getMessage() for r in caplog.records)
    run = MlflowClient(uri).get_run(tracker.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.metrics == {"after": 1.0}
    assert run.data.tags[UNRECORDED_TAG] == "dataset demos-senavo (0123456789abcdef)"


def test_a_lost_race_is_retried_and_the_input_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr("lwh.tracking.mlflow_tracker.DATASET_BACKOFF_S", 0.0)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "lwh", tmp_path / "mlruns", "run", {})
    real = tracker.client.log_inputs
    calls = []

    def once_then_real(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise MlflowException("(sqlite3.IntegrityError) UNIQUE constraint failed", error_code=BAD_REQUEST)
        return real(*args, **kwargs)

    tracker.client.log_inputs = once_then_real
    tracker.log_dataset(**DATASET)
    tracker.close()
    assert len(calls) == 2
    run = MlflowClient(uri).get_run(tracker.run_id)
    assert [d.dataset.name for d in run.inputs.dataset_inputs] == ["demos-senavo"]
    assert UNRECORDED_TAG not in run.data.tags
