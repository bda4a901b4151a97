"""Copy an MLflow run into another experiment: its params, every metric's full history (steps
and timestamps kept), its tags, its artifacts, its status and times.

``python -m experiments adopt <preset> --from <experiment>`` uses it to give a preset's cells
the finished runs of another experiment trained with the same config (Fig. 6's σ_h = 0.4,
β = 5e-5 cells are Table I's LwH runs), so that no finished run is trained twice and each
experiment stays self-contained for ``status``, ``analysis`` and ``export``.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable
from pathlib import Path

from mlflow.entities import Metric, Param, RunTag
from mlflow.tracking import MlflowClient

from lwh.tracking.tags import COPIED_FROM_TAG, RUN_KEY_TAG

__all__ = ["COPIED_FROM_TAG", "copy_run", "write_run"]

log = logging.getLogger(__name__)

# MLflow's limits on one log_batch call.
_MAX_METRICS = 1000
_MAX_PARAMS = 100
_MAX_TAGS = 100


def write_run(
    client: MlflowClient,
    experiment_id: str,
    *,
    run_name: str | None,
    start_time: int | None,
    end_time: int | None,
    status: str,
    params: dict[str, str],
    tags: dict[str, str],
    metrics: list[Metric],
    artifacts: Callable[[str], None] | None = None,
) -> str:
    """Write a whole run into ``experiment_id`` (a copy or a restore); return its run id.

    ``tags`` must hold :data:`COPIED_FROM_TAG`: it is set at the run's first write, so that
    a run cut short is never taken for another by its params. ``artifacts(run_id)`` logs the
    artifacts. The run key tag (``lwh.run_key``) is written last, once the run is complete
    and terminated with ``status``, so a run cut short is never taken for the cell's run; if
    any step fails the partial run is deleted (soft) and the error raised.
    """
    tags = dict(tags)
    run_key = tags.pop(RUN_KEY_TAG, None)
    run = client.create_run(
        experiment_id, start_time=start_time, run_name=run_name, tags={COPIED_FROM_TAG: tags[COPIED_FROM_TAG]}
    )
    new_id = run.info.run_id
    try:
        param_list = [Param(k, v) for k, v in sorted(params.items())]
        for i in range(0, len(param_list), _MAX_PARAMS):
            client.log_batch(new_id, params=param_list[i : i + _MAX_PARAMS], synchronous=True)
        tag_list = [RunTag(k, v) for k, v in sorted(tags.items())]
        for i in range(0, len(tag_list), _MAX_TAGS):
            client.log_batch(new_id, tags=tag_list[i : i + _MAX_TAGS], synchronous=True)
        for i in range(0, len(metrics), _MAX_METRICS):
            client.log_batch(new_id, metrics=metrics[i : i + _MAX_METRICS], synchronous=True)
        if artifacts is not None:
            artifacts(new_id)
        client.set_terminated(new_id, status=status, end_time=end_time)
        if run_key is not None:
            client.set_tag(new_id, RUN_KEY_TAG, run_key)
    except BaseException:
        try:
            client.delete_run(new_id)
        except Exception as err:  # the original error matters more
            log.warning("could not delete the partial run %s: %s", new_id, err)
        raise
    return new_id


def copy_run(
    client: MlflowClient,
    run_id: str,
    experiment_id: str,
    tags: dict[str, str] | None = None,
    source: MlflowClient | None = None,
) -> str:
    """Copy run ``run_id`` into experiment ``experiment_id``; return the copy's run id.

    The run is read through ``source`` (another store, such as a second machine's sqlite
    file) or, by default, through ``client``, which writes the copy (:func:`write_run`).

    ``tags`` are set on the copy over the original's (system ``mlflow.*`` tags other than the
    run name are not copied; nor are logged dataset inputs); the copy also gets
    :data:`COPIED_FROM_TAG`, from its first write. The run key tag (``lwh.run_key``) is
    written last, once the copy is complete and terminated, so a copy cut short is never
    taken for the cell's run. If any step fails the partial copy is deleted (soft) and the
    error raised: the original is only read.
    """
    source = source or client
    src = source.get_run(run_id)
    src_exp = source.get_experiment(src.info.experiment_id)
    new_tags = {k: v for k, v in src.data.tags.items() if not k.startswith("mlflow.")}
    new_tags.update(tags or {})
    new_tags[COPIED_FROM_TAG] = f"{src_exp.name}/{run_id}"
    metrics: list[Metric] = []
    for key in sorted(src.data.metrics):
        metrics += [Metric(key, m.value, m.timestamp, m.step) for m in source.get_metric_history(run_id, key)]

    def artifacts(new_id: str) -> None:
        if source.list_artifacts(run_id):
            with tempfile.TemporaryDirectory() as tmp:
                local = source.download_artifacts(run_id, "", tmp)
                client.log_artifacts(new_id, str(Path(local)))

    return write_run(
        client,
        experiment_id,
        run_name=src.info.run_name or None,
        start_time=src.info.start_time,
        end_time=src.info.end_time,
        status=src.info.status,
        params=dict(src.data.params),
        tags=new_tags,
        metrics=metrics,
        artifacts=artifacts,
    )
