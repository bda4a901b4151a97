"""MLflow backend: batched metric writes, resumable runs without duplicated steps, and
training that goes on while the tracking store is unreachable."""

from __future__ import annotations

import json
import logging
import random
import time
from pathlib import Path
from typing import Any

from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

from lwh.tracking.outage import METRICS_PER_BATCH, STORES, OutageWriter, _StoreState
from lwh.tracking.runlog import about
from lwh.tracking.spool import MetricSpool, spool_path, spooled_steps
from lwh.tracking.store import (
    _REFUSED_CODES,
    _short,
    _unreachable,
    experiment_id,
    is_transient,
    open_store,
    retry_transient,
)
from lwh.tracking.tags import (
    EARLIER_FAILURE_TAG,
    FAILURE_TAG,
    RESUMED_TAG,
    RUN_DIR_TAG,
    UNRECORDED_TAG,
)

log = logging.getLogger(__name__)

#: MLflow accepts at most this many params per log_batch call.
_PARAMS_PER_BATCH = 100

#: close() tries this many more times, this many seconds apart, before it gives up.
CLOSE_RETRY_DELAYS_S = (2.0, 5.0, 10.0)
#: At most this many metric points are kept in memory per run during an outage (~250 B each:
#: 25 MB; ~3.5 h of a single run's logging at 17,000 env steps/s). Beyond, the oldest stay
#: only in the run directory's spool (read back when the store answers again); a run with no
#: run directory drops them, with an ERROR and the run's tag ``tracking.dropped_points``.
MAX_BUFFERED_POINTS = 100_000
#: An input dataset is offered to the store this many times, DATASET_BACKOFF_S x 2^k apart
#: (jittered), before the run goes on without it (a WARNING and :data:`UNRECORDED_TAG`).
DATASET_ATTEMPTS = 6
DATASET_BACKOFF_S = 0.05


class MlflowTracker(OutageWriter):
    """One MLflow run.

    Metrics are buffered and written with ``log_batch`` at most every ``flush_every_s``
    seconds (and at checkpoints and the end): one sqlite write costs ~25 ms, so writing each
    metric alone would cost more than the training. When a run is resumed, the last logged
    step of each metric is read back and earlier-or-equal steps are dropped, so the replayed
    part after the last checkpoint creates no duplicates.

    Creating the run and writing its params fail hard (a store that is down at the start is
    an error naming it). Later, a store that cannot be reached does not stop training:
    metrics, tags and artifacts stay buffered in order and are retried after
    ``retry_every_s`` (default ``flush_every_s``, at least 1 s), then after twice as long
    each time, up to :data:`MAX_RETRY_EVERY_S`; the outage is logged once
    (WARNING) and its recovery too, and the run gets the tags ``tracking.outages`` and
    ``tracking.buffered_max``. Points are written with their original timestamps, and the
    store drops an exact duplicate, so a retried batch lands once.

    While points wait for the store they are also appended to a spool in the run directory
    (:mod:`lwh.tracking.spool`; the ``lwh.run_dir`` tag names it), so a process killed during
    an outage loses none: the run resumed from its checkpoint writes what the store lacks,
    each point once, and replays nothing the spool already holds. The spool is removed once
    the store has every point.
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
        retry_every_s: float | None = None,
    ):
        self.client = open_store(tracking_uri)
        self.tracking_uri = tracking_uri
        self.run_name = run_name
        self.run_dir = tags.get(RUN_DIR_TAG)  # where the run's files stay if the store is lost
        self._about = about(self.run_dir)  # its log lines go to its own run.log
        self.flush_every_s = flush_every_s
        self.retry_every_s = max(flush_every_s, 1.0) if retry_every_s is None else retry_every_s
        self._store = STORES.setdefault(tracking_uri, _StoreState())
        self._buffer: list[Metric] = []
        self._pending_tags: dict[str, str] = {}
        self._pending_artifacts: list[tuple[Path, str | None]] = []
        self._last_flush = time.monotonic()
        self._logged_up_to: dict[str, int] = {}
        self._outage_since: float | None = None  # this run's current outage (time.time())
        self._outages = 0
        self._buffered_max = 0
        self._dropped = 0
        self._spool: MetricSpool | None = None
        self._unspooled = 0  # the buffer's last points not in the spool yet
        self._spool_used = False  # the spool file may exist
        self._spilled = False  # the spool holds points no longer in the buffer
        self._spill_warned = False  # said so, in this outage
        self._spooled_up_to: dict[str, int] = {}  # steps read back from an earlier spool
        #: A resumed run's tags as the store had them before this process took it on.
        self.previous_tags: dict[str, str] = {}
        try:
            self.run_id = self._start(experiment, artifact_root, run_name, tags, resume_run_id)
            self._store.reached()
        except Exception as err:
            if isinstance(err, MlflowException) and err.error_code in _REFUSED_CODES:
                raise MlflowException(
                    f"the tracking server {tracking_uri} refused this run ({_short(err)}); give "
                    "its credentials in MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD (or "
                    "~/.mlflow/credentials)",
                    error_code=err.error_code,
                ) from err
            if not is_transient(err):
                raise
            raise _unreachable(tracking_uri, "cannot start the MLflow run", err) from err
        if self.run_dir is not None:
            self._spool = MetricSpool(spool_path(Path(self.run_dir), self.run_id))
            if resume_run_id is not None:
                self._take_spool()

    def _take_spool(self) -> None:
        """A resumed run: the points an earlier process spooled that the store lacks go first
        into the buffer; replayed steps up to theirs are not logged again."""
        assert self._spool is not None
        if not self._spool.exists():
            return
        self._spool_used = True
        points = self._spool.read(self._logged_up_to)
        if not points:
            self._spool.clear()
            self._spool_used = False
            return
        self._buffer = points
        self._spooled_up_to = spooled_steps(points)
        log.info(
            "%s: %d metric points spooled in %s during an earlier outage are written now",
            self.run_name,
            len(points),
            self._spool.path,
            extra=self._about,
        )
        self.flush()

    def _start(
        self,
        experiment: str,
        artifact_root: Path,
        run_name: str,
        tags: dict[str, str],
        resume_run_id: str | None,
    ) -> str:
        if resume_run_id is None:
            exp_id = experiment_id(self.client, experiment, artifact_root)
            return retry_transient(self.client.create_run, exp_id, run_name=run_name, tags=tags).info.run_id
        run = retry_transient(self.client.get_run, resume_run_id)
        self.previous_tags = dict(run.data.tags)
        for key in run.data.metrics:
            history = retry_transient(self.client.get_metric_history, resume_run_id, key)
            self._logged_up_to[key] = max(m.step for m in history)
        retry_transient(self.client.update_run, resume_run_id, status="RUNNING")
        resumed = str(int(run.data.tags.get(RESUMED_TAG, "0")) + 1)
        retry_transient(self.client.set_tag, resume_run_id, RESUMED_TAG, resumed)
        failure = run.data.tags.get(FAILURE_TAG)
        if failure is not None:  # its process died; it goes on, so it has not failed (yet)
            retry_transient(self.client.set_tag, resume_run_id, EARLIER_FAILURE_TAG, failure)
            retry_transient(self.client.delete_tag, resume_run_id, FAILURE_TAG)
        return resume_run_id

    def log_params(self, params: dict[str, Any]) -> None:
        """Write all params (strings of at most 6000 characters); fails hard (run start)."""
        items = [Param(k, str(v)[:6000]) for k, v in sorted(params.items())]
        for i in range(0, len(items), _PARAMS_PER_BATCH):
            retry_transient(self.client.log_batch, self.run_id, params=items[i : i + _PARAMS_PER_BATCH])
        self._store.reached()

    def set_tags(self, tags: dict[str, str]) -> None:
        """Write tags (kept and retried if the store cannot be reached)."""
        self._pending_tags.update({k: str(v) for k, v in tags.items()})
        self.flush()

    def log_dataset(self, name: str, digest: str, source: str, profile: dict[str, Any], context: str) -> None:
        """An MLflow input dataset (``Dataset`` with its digest, a local file as its source,
        ``profile`` as JSON), tagged with its context (``mlflow.data.context``).

        Bookkeeping, never a reason to stop training: runs that start together (a sweep's
        processes) log the same dataset at once, and MLflow's get-or-create of its row is
        not atomic, so the losers of that race get a UNIQUE-constraint error (``BAD_REQUEST``)
        from the store. ``log_inputs`` is idempotent (an existing dataset and input are
        reused), so any failure is tried again, :data:`DATASET_ATTEMPTS` times in all; then
        the run goes on without the record, with a WARNING and :data:`UNRECORDED_TAG`.
        """
        dataset = Dataset(name, digest, "local", json.dumps({"uri": source}), profile=json.dumps(profile))
        inputs = [DatasetInput(dataset, tags=[InputTag(MLFLOW_DATASET_CONTEXT, context)])]
        for k in range(DATASET_ATTEMPTS):
            try:
                retry_transient(self.client.log_inputs, self.run_id, datasets=inputs)
            except Exception as err:
                if k + 1 < DATASET_ATTEMPTS:
                    time.sleep(DATASET_BACKOFF_S * 2**k * random.uniform(0.5, 1.5))
                    continue
                self._unrecorded(f"dataset {name} ({digest})", err)
                return
            self._store.reached()
            return

    def _unrecorded(self, what: str, err: BaseException) -> None:
        """Say that ``what`` could not be recorded (WARNING), and tag the run with it."""
        log.warning(
            "%s: %s not recorded in %s after %d tries (%s); the run goes on without it",
            self.run_name,
            what,
            self.tracking_uri,
            DATASET_ATTEMPTS,
            _short(err),
            extra=self._about,
        )
        earlier = self._pending_tags.get(UNRECORDED_TAG) or self.previous_tags.get(UNRECORDED_TAG)
        self.set_tags({UNRECORDED_TAG: what if not earlier else f"{earlier}; {what}"})

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Buffer metrics at ``step``; flush when the buffer is old or full."""
        now_ms = int(time.time() * 1000)
        for key, value in metrics.items():
            if step <= max(self._logged_up_to.get(key, -1), self._spooled_up_to.get(key, -1)):
                continue  # already written, or spooled, before an interruption
            self._buffer.append(Metric(key, float(value), now_ms, int(step)))
            self._unspooled += 1
        if len(self._buffer) > MAX_BUFFERED_POINTS:
            self._spool_tail()  # every point on disk: the oldest can leave the memory
        if len(self._buffer) > MAX_BUFFERED_POINTS and self._spool_used and not self._unspooled:
            assert self._spool is not None
            if not self._spill_warned:
                self._spill_warned = True
                log.warning(
                    "%s: more than %d metric points buffered while %s is unreachable: the "
                    "oldest are kept in %s only, and read back from there once it answers",
                    self.run_name,
                    MAX_BUFFERED_POINTS,
                    self.tracking_uri,
                    self._spool.path,
                    extra=self._about,
                )
            self._spilled = True
            del self._buffer[: len(self._buffer) - MAX_BUFFERED_POINTS]
        elif len(self._buffer) > MAX_BUFFERED_POINTS:
            excess = len(self._buffer) - MAX_BUFFERED_POINTS
            if self._dropped == 0:
                log.error(
                    "%s: more than %d metric points buffered while %s is unreachable: dropping "
                    "the oldest (the count goes to the run's tag tracking.dropped_points)",
                    self.run_name,
                    MAX_BUFFERED_POINTS,
                    self.tracking_uri,
                    extra=self._about,
                )
            del self._buffer[:excess]
            self._unspooled = min(self._unspooled, len(self._buffer))
            self._dropped += excess
        if (
            len(self._buffer) >= METRICS_PER_BATCH
            or time.monotonic() - self._last_flush >= self.flush_every_s
        ):
            self.flush()

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        """Copy a file into the run's artifact store (kept and retried if the store cannot
        be reached: the file must stay where it is)."""
        if not Path(path).is_file():
            raise FileNotFoundError(f"no artifact file {path}")
        self._pending_artifacts.append((Path(path), artifact_path))
        self.flush()

    def flush(self) -> None:
        """Write the buffered metrics, then any tags and artifacts kept from an outage. If
        the store cannot be reached, everything stays buffered for a later flush (after the
        store's retry time) and training goes on; a refusal (bad value) raises."""
        self._last_flush = time.monotonic()
        written = self._attempt_pending()
        if written and self._outage_since is not None:
            self._recovered()

    def close(self, status: str = "FINISHED") -> None:
        """Flush and end the run with ``status``. If the store cannot be reached, retry
        after :data:`CLOSE_RETRY_DELAYS_S`; what still is not written is named in an ERROR
        (the run directory keeps the files), and close returns: the other runs of a
        population still close."""
        delays = list(CLOSE_RETRY_DELAYS_S)
        refused: Exception | None = None
        while True:
            self._store.retry_at = 0.0  # close tries now, whatever the retry time
            try:
                written = self._attempt_pending()
            except Exception as err:  # a refusal: end the run anyway, then raise it
                refused, written = err, True
            if written and self._outage_since is not None:
                self._recovered()
            if written and self._attempt(lambda: self._end(status)):
                break
            if not delays or self._store.gave_up:
                self._store.gave_up = True
                self._give_up(status)
                break
            time.sleep(delays.pop(0))
        if refused is not None:
            raise refused

    def _end(self, status: str) -> None:
        self._write(self.client.set_terminated, self.run_id, status)
