"""MLflow backend: batched metric writes, resumable runs without duplicated steps."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

#: MLflow accepts at most this many metrics / params per log_batch call.
_METRICS_PER_BATCH = 1000
_PARAMS_PER_BATCH = 100


def default_tracking_uri(launch_dir: Path) -> str:
    """``$MLFLOW_TRACKING_URI`` if set, else an sqlite store ``mlflow.db`` in ``launch_dir``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{(launch_dir / 'mlflow.db').resolve()}"


def prepare_store(tracking_uri: str, experiment: str, artifact_root: Path) -> None:
    """Create the store (its tables) and the experiment now. Processes that open a new
    sqlite store at the same moment race on its schema migration; a launcher calls this
    once before it starts them."""
    MlflowTracker._experiment_id(MlflowClient(tracking_uri=tracking_uri), experiment, artifact_root)


class MlflowTracker:
    """One MLflow run.

    Metrics are buffered and written with ``log_batch`` at most every ``flush_every_s``
    seconds (and at checkpoints and the end): one sqlite write costs ~25 ms, so writing each
    metric alone would cost more than the training. When a run is resumed, the last logged
    step of each metric is read back and earlier-or-equal steps are dropped, so the replayed
    part after the last checkpoint creates no duplicates.
    """

    def __init__(
        self,
        tracking_uri: str,
        experiment: str,
        artifact_root: Path,
        run_name: str,
        tags: dict[str, str],
        resume_run_id: str | None = None,
        flush_every_s: float = 30.0,
    ):
        self.client = MlflowClient(tracking_uri=tracking_uri)
        self.tracking_uri = tracking_uri
        self.flush_every_s = flush_every_s
        self._buffer: list[Metric] = []
        self._last_flush = time.monotonic()
        self._logged_up_to: dict[str, int] = {}
        if resume_run_id is not None:
            self.run_id = resume_run_id
            run = self.client.get_run(resume_run_id)
            for key in run.data.metrics:
                history = self.client.get_metric_history(resume_run_id, key)
                self._logged_up_to[key] = max(m.step for m in history)
            self.client.update_run(resume_run_id, status="RUNNING")
            self.client.set_tag(resume_run_id, "resumed", str(int(run.data.tags.get("resumed", "0")) + 1))
        else:
            exp_id = self._experiment_id(self.client, experiment, artifact_root)
            run = self.client.create_run(exp_id, run_name=run_name, tags=tags)
            self.run_id = run.info.run_id

    @staticmethod
    def _experiment_id(client: MlflowClient, experiment: str, artifact_root: Path) -> str:
        """The experiment's id, creating it if needed. Runs started together (a launcher's
        processes) may race to create it: the loser reads the winner's."""
        exp = client.get_experiment_by_name(experiment)
        if exp is not None:
            return exp.experiment_id
        artifact_root.mkdir(parents=True, exist_ok=True)
        try:
            return client.create_experiment(experiment, artifact_location=artifact_root.resolve().as_uri())
        except MlflowException:
            exp = client.get_experiment_by_name(experiment)
            if exp is None:
                raise
            return exp.experiment_id

    def log_params(self, params: dict[str, Any]) -> None:
        """Write all params (strings of at most 6000 characters)."""
        items = [Param(k, str(v)[:6000]) for k, v in sorted(params.items())]
        for i in range(0, len(items), _PARAMS_PER_BATCH):
            self.client.log_batch(self.run_id, params=items[i : i + _PARAMS_PER_BATCH])

    def set_tags(self, tags: dict[str, str]) -> None:
        """Write tags."""
        self.client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_dataset(self, name: str, digest: str, source: str, profile: dict[str, Any], context: str) -> None:
        """An MLflow input dataset (``Dataset`` with its digest, a local file as its source,
        ``profile`` as JSON), tagged with its context (``mlflow.data.context``)."""
        dataset = Dataset(name, digest, "local", json.dumps({"uri": source}), profile=json.dumps(profile))
        tag = InputTag("mlflow.data.context", context)
        self.client.log_inputs(self.run_id, datasets=[DatasetInput(dataset, tags=[tag])])

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Buffer metrics at ``step``; flush when the buffer is old or full."""
        now_ms = int(time.time() * 1000)
        for key, value in metrics.items():
            if step <= self._logged_up_to.get(key, -1):
                continue  # already written before an interruption
            self._buffer.append(Metric(key, float(value), now_ms, int(step)))
        if (
            len(self._buffer) >= _METRICS_PER_BATCH
            or time.monotonic() - self._last_flush >= self.flush_every_s
        ):
            self.flush()

    def flush(self) -> None:
        """Write the buffered metrics."""
        while self._buffer:
            chunk, self._buffer = self._buffer[:_METRICS_PER_BATCH], self._buffer[_METRICS_PER_BATCH:]
            self.client.log_batch(self.run_id, metrics=chunk)
            for m in chunk:
                self._logged_up_to[m.key] = max(self._logged_up_to.get(m.key, -1), m.step)
        self._last_flush = time.monotonic()

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        """Copy a file into the run's artifact store."""
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def close(self, status: str = "FINISHED") -> None:
        """Flush and end the run with ``status``."""
        try:
            self.flush()
        finally:
            self.client.set_terminated(self.run_id, status=status)
