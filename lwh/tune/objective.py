"""A trial's result, read back from MLflow by its run key: the objective of its finished run
(the mean of the last ``last_k`` points of a metric), pruned, or failed."""

from __future__ import annotations

from dataclasses import dataclass

from lwh.tracking.previous import previous_runs, run_that_counts


@dataclass(frozen=True)
class TrialOutcome:
    """What to tell the study: ``state`` COMPLETE (with ``value``), PRUNED or FAIL (``why``);
    ``run_id``: the run it comes from (None: no run of the key)."""

    state: str
    value: float | None = None
    run_id: str | None = None
    why: str = ""


def objective(history: list[tuple[int, float]], last_k: int) -> float | None:
    """The mean of the last ``last_k`` values by step (None: no values)."""
    if not history:
        return None
    values = [v for _, v in sorted(history)[-last_k:]]
    return sum(values) / len(values)


def trial_outcome(tracking_uri: str, experiment: str, key: str, metric: str, last_k: int) -> TrialOutcome:
    """The outcome of the run of ``key`` in ``experiment`` that counts
    (:func:`~lwh.tracking.previous.run_that_counts`): a finished run's objective, else pruned
    or failed."""
    from lwh.tracking.store import open_store

    run = run_that_counts(previous_runs(tracking_uri, experiment, key))
    if run is None:
        return TrialOutcome("FAIL", None, None, "no run of its key in MLflow")
    if run.status == "FINISHED":
        history = open_store(tracking_uri).get_metric_history(run.run_id, metric)
        value = objective([(m.step, m.value) for m in history], last_k)
        if value is None:
            return TrialOutcome("FAIL", None, run.run_id, f"its run logged no {metric}")
        return TrialOutcome("COMPLETE", value, run.run_id)
    if run.pruned:
        return TrialOutcome("PRUNED", None, run.run_id, run.pruned)
    return TrialOutcome("FAIL", None, run.run_id, run.failure or f"its run ended {run.status}")
