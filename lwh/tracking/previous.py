"""Earlier runs of the same run key in an MLflow experiment: what a re-run sweep reuses."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from lwh.tracking.runs import UnknownExperimentError, iter_runs
from lwh.tracking.tags import (
    FAILURE_TAG,
    PROGRESS_TAG,
    PRUNED_TAG,
    RETIRED_TAG,
    RUN_DIR_TAG,
    RUN_KEY_TAG,
    Progress,
)

__all__ = [
    "RUN_KEY_TAG",
    "PreviousRun",
    "fail_abandoned",
    "previous_runs",
    "retire_run",
    "run_that_counts",
    "tag_run",
]

R = TypeVar("R")


@dataclass(frozen=True)
class PreviousRun:
    """An earlier MLflow run with the same key."""

    run_id: str
    status: str  # RUNNING, FINISHED, FAILED, KILLED, SCHEDULED
    run_dir: Path | None
    start_time_ms: int
    success_rate: float | None  # its last eval/success_rate
    last_seen_s: float  # unix time of its last heartbeat (lwh.progress), else of its start
    failure: str | None = None  # a failed run's failure tag
    pruned: str | None = None  # a trial's run stopped by its study's pruner: why


def run_that_counts(
    runs: Iterable[R],
    status: Callable[[R], str] = lambda r: r.status,  # type: ignore[attr-defined]
    started_ms: Callable[[R], Any] = lambda r: r.start_time_ms,  # type: ignore[attr-defined]
) -> R | None:
    """Of the runs of one run key (one cell, one trial), the one that counts: the newest
    FINISHED run (a finished run settles the key, whatever came after it: a run restored from
    an export keeps its old start time, a later attempt may have been cut short), else the
    newest; None for no runs. Sweeps (:func:`lwh.train.reuse.decide`), trials
    (:func:`lwh.tune.objective.trial_outcome`), the analysis cells and ``experiments status``
    all choose with this."""
    return max(runs, key=lambda r: (status(r) == "FINISHED", started_ms(r) or 0), default=None)


def previous_runs(tracking_uri: str, experiment: str, run_key: str) -> list[PreviousRun]:
    """The active (not deleted) runs tagged with ``run_key`` in ``experiment``, newest first
    (none if the store or the experiment does not exist yet)."""
    try:
        found = list(iter_runs(tracking_uri, [experiment], tags={RUN_KEY_TAG: run_key}, params=False))
    except (UnknownExperimentError, FileNotFoundError):
        return []
    out = []
    for r in found:
        run_dir = r.tags.get(RUN_DIR_TAG)
        beat = Progress.parse(r.tags.get(PROGRESS_TAG))
        out.append(
            PreviousRun(
                run_id=r.run_id,
                status=r.status,
                run_dir=Path(run_dir) if run_dir else None,
                start_time_ms=int(r.start_time or 0),
                success_rate=r.metrics.get("eval/success_rate"),
                last_seen_s=max(float(beat.time or 0) if beat else 0.0, (r.start_time or 0) / 1000),
                failure=r.tags.get(FAILURE_TAG),
                pruned=r.tags.get(PRUNED_TAG),
            )
        )
    return out


def retire_run(tracking_uri: str, run_id: str, reason: str) -> None:
    """Soft-delete an interrupted run that left no checkpoint (its replacement starts from
    scratch; ``mlflow runs restore`` brings it back), with ``reason`` as a tag."""
    from lwh.tracking.store import open_store

    client = open_store(tracking_uri)
    client.set_tag(run_id, RETIRED_TAG, reason[:5000])
    client.delete_run(run_id)


def tag_run(tracking_uri: str, run_id: str, tags: dict[str, str]) -> None:
    """Set tags on an existing run."""
    from lwh.tracking.store import open_store

    client = open_store(tracking_uri)
    for key, value in tags.items():
        client.set_tag(run_id, key, value)


def fail_abandoned(tracking_uri: str, experiment: str, run_key: str, run_dir: Path, reason: str) -> list[str]:
    """End FAILED, with ``reason`` as the failure tag, the runs of ``run_key`` in ``run_dir``
    still RUNNING: a process that held them died without closing them (killed -9, by the
    OOM killer or a scheduler's memory limit). The ids of the runs ended."""
    from lwh.tracking.store import open_store

    ended = []
    for run in previous_runs(tracking_uri, experiment, run_key):
        if run.status != "RUNNING" or run.run_dir is None or Path(run.run_dir) != Path(run_dir):
            continue
        client = open_store(tracking_uri)
        client.set_tag(run.run_id, FAILURE_TAG, reason[:5000])
        client.set_terminated(run.run_id, "FAILED")
        ended.append(run.run_id)
    return ended
