"""Earlier runs of the same run key in an MLflow experiment: what a re-run sweep reuses."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mlflow.entities import ViewType
from mlflow.tracking import MlflowClient

#: The tag that holds a run's key (``lwh.sweep.run_key``).
RUN_KEY_TAG = "lwh.run_key"


@dataclass(frozen=True)
class PreviousRun:
    """An earlier MLflow run with the same key."""

    run_id: str
    status: str  # RUNNING, FINISHED, FAILED, KILLED, SCHEDULED
    run_dir: Path | None
    start_time_ms: int
    success_rate: float | None  # its last eval/success_rate
    last_seen_s: float  # unix time of its last heartbeat (lwh.progress), else of its start


def previous_runs(tracking_uri: str, experiment: str, run_key: str) -> list[PreviousRun]:
    """The active (not deleted) runs tagged with ``run_key`` in ``experiment``, newest first."""
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    runs = client.search_runs(
        [exp.experiment_id],
        filter_string=f"tags.`{RUN_KEY_TAG}` = '{run_key}'",
        run_view_type=ViewType.ACTIVE_ONLY,
        order_by=["attributes.start_time DESC"],
        max_results=100,
    )
    out = []
    for r in runs:
        run_dir = r.data.tags.get("run_dir")
        try:
            beat = float(json.loads(r.data.tags.get("lwh.progress", "{}")).get("time", 0))
        except (ValueError, AttributeError):
            beat = 0.0
        out.append(
            PreviousRun(
                run_id=r.info.run_id,
                status=r.info.status,
                run_dir=Path(run_dir) if run_dir else None,
                start_time_ms=int(r.info.start_time or 0),
                success_rate=r.data.metrics.get("eval/success_rate"),
                last_seen_s=max(beat, (r.info.start_time or 0) / 1000),
            )
        )
    return out


def retire_run(tracking_uri: str, run_id: str, reason: str) -> None:
    """Soft-delete an interrupted run that left no checkpoint (its replacement starts from
    scratch; ``mlflow runs restore`` brings it back), with ``reason`` as a tag."""
    client = MlflowClient(tracking_uri=tracking_uri)
    client.set_tag(run_id, "lwh.retired", reason[:5000])
    client.delete_run(run_id)


def tag_run(tracking_uri: str, run_id: str, tags: dict[str, str]) -> None:
    """Set tags on an existing run."""
    client = MlflowClient(tracking_uri=tracking_uri)
    for key, value in tags.items():
        client.set_tag(run_id, key, value)
