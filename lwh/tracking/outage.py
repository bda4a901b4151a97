"""Writing to a tracking store that may be down: each write retried while the store is
believed up, an outage shared by a process's trackers (one failed write, then everyone waits
for the retry time, backing off to :data:`MAX_RETRY_EVERY_S`), what is unwritten kept in
order and spooled to the run directory, the outage and its recovery logged and tagged.
:class:`~lwh.tracking.mlflow_tracker.MlflowTracker` writes through :class:`OutageWriter`."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from mlflow.entities import Metric, RunTag

from lwh.tracking.spool import MetricSpool
from lwh.tracking.store import WRITE_ATTEMPTS, TrackingUnavailableError, _short, is_transient, retry_transient
from lwh.tracking.tags import BUFFERED_MAX_TAG, DROPPED_POINTS_TAG, OUTAGES_TAG

log = logging.getLogger(__name__)
T = TypeVar("T")

#: MLflow accepts at most this many metrics per log_batch call.
METRICS_PER_BATCH = 1000
#: During an outage the store is tried again after retry_every_s, then twice as long after
#: each failure, up to this (a server that hangs or a network that drops packets costs a
#: timeout per try).
MAX_RETRY_EVERY_S = 300.0


@dataclass
class _StoreState:
    """What this process's trackers know of one store. An outage is shared: once a tracker
    finds the store down, the others (a population's members) wait for the retry time
    instead of each paying for a failed write."""

    down_since: float | None = None  # time.time() of the first failed write
    failures: int = 0  # failed tries since
    retry_at: float = 0.0  # time.monotonic(): no write before then
    gave_up: bool = False  # a tracker's close() exhausted its retries: others try once

    def reached(self) -> None:
        """A write went through: the store is up, for every tracker of this process (a run
        that starts after another one's close gave up must not wait for that one's retry
        time, up to :data:`MAX_RETRY_EVERY_S`)."""
        self.down_since, self.failures, self.retry_at, self.gave_up = None, 0, 0.0, False


#: This process's knowledge of each store, by tracking URI.
STORES: dict[str, _StoreState] = {}


class OutageWriter:
    """The writing half of a tracked run: a run's buffered metrics, tags and artifacts
    written to its store, and what happens when the store cannot be reached. The tracker
    that uses it sets the attributes below before its first write."""

    client: Any
    run_id: str
    run_name: str
    tracking_uri: str
    run_dir: str | None
    retry_every_s: float
    _about: dict[str, Any]
    _store: _StoreState
    _buffer: list[Metric]
    _pending_tags: dict[str, str]
    _pending_artifacts: list[tuple[Path, str | None]]
    _logged_up_to: dict[str, int]
    _outage_since: float | None
    _outages: int
    _buffered_max: int
    _dropped: int
    _spool: MetricSpool | None
    _unspooled: int
    _spool_used: bool
    _spilled: bool
    _spill_warned: bool

    def _write(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """One write: retried while the store is believed up; during an outage tried once,
        and not before the store's retry time (:class:`TrackingUnavailableError` then)."""
        store = self._store
        if store.down_since is not None and time.monotonic() < store.retry_at:
            raise TrackingUnavailableError(f"waiting to retry {self.tracking_uri}")
        attempts = 1 if store.down_since is not None else WRITE_ATTEMPTS
        try:
            result = retry_transient(fn, *args, attempts=attempts, **kwargs)
        except Exception as err:
            if is_transient(err):
                if store.down_since is None:
                    store.down_since = time.time()
                wait = self.retry_every_s * 2.0 ** min(store.failures, 30)
                store.failures += 1
                store.retry_at = time.monotonic() + min(wait, max(MAX_RETRY_EVERY_S, self.retry_every_s))
            raise
        store.reached()
        return result

    def _write_pending(self) -> None:
        """Metrics (in chunks, each removed once written), then tags, then artifacts."""
        store = self._store
        if self._spilled and not (store.down_since is not None and time.monotonic() < store.retry_at):
            # About to try the store: the points kept on disk only come back, oldest first.
            assert self._spool is not None
            tail = self._buffer[len(self._buffer) - self._unspooled :] if self._unspooled else []
            self._buffer = self._spool.read(self._logged_up_to) + tail
            self._spilled = False
        while self._buffer:
            chunk = self._buffer[:METRICS_PER_BATCH]
            try:
                self._write(self.client.log_batch, self.run_id, metrics=chunk)
            except Exception as err:
                if not is_transient(err):
                    del self._buffer[: len(chunk)]  # refused: retrying would not help
                raise
            del self._buffer[: len(chunk)]
            self._unspooled = min(self._unspooled, len(self._buffer))
            for m in chunk:
                self._logged_up_to[m.key] = max(self._logged_up_to.get(m.key, -1), m.step)
        if self._pending_tags:
            tags, self._pending_tags = self._pending_tags, {}
            try:
                self._write(self.client.log_batch, self.run_id, tags=[RunTag(k, v) for k, v in tags.items()])
            except Exception as err:
                if is_transient(err):
                    self._pending_tags = {**tags, **self._pending_tags}
                raise
        while self._pending_artifacts:
            path, artifact_path = self._pending_artifacts[0]
            try:
                self._write(self.client.log_artifact, self.run_id, str(path), artifact_path)
            except Exception as err:
                if not is_transient(err):
                    self._pending_artifacts.pop(0)
                raise
            self._pending_artifacts.pop(0)

    def _attempt_pending(self) -> bool:
        """:meth:`_write_pending`, with the spool kept to it: what is left unwritten is
        spooled, and the spool is removed once nothing is."""
        written = self._attempt(self._write_pending)
        if not written:
            self._spool_tail()
        elif self._spool_used and not self._buffer and not self._spilled:
            assert self._spool is not None
            self._spool.clear()
            self._spool_used = False
        return written

    def _spool_tail(self) -> None:
        """Append the buffered points not spooled yet to the spool (if the run has one)."""
        if self._spool is None or not self._unspooled:
            return
        try:
            self._spool.append(self._buffer[len(self._buffer) - self._unspooled :])
        except OSError as err:  # a full disk must not stop training: the memory still has them
            log.warning(
                "%s: could not spool metric points to %s (%s)",
                self.run_name,
                self._spool.path,
                err,
                extra=self._about,
            )
            return
        self._unspooled = 0
        self._spool_used = True

    def _attempt(self, write: Callable[[], None]) -> bool:
        """Run ``write``; False, with the outage noted, if the store cannot be reached."""
        try:
            write()
        except Exception as err:
            if not is_transient(err):
                raise
            self._note_outage(err)
            return False
        return True

    def _note_outage(self, err: BaseException) -> None:
        self._buffered_max = max(self._buffered_max, len(self._buffer))
        if self._outage_since is not None:
            return
        self._outage_since = self._store.down_since or time.time()
        self._outages += 1
        log.warning(
            "%s: tracking store %s unreachable since %s, %d metric points buffered, retrying "
            "after %g s, then less often (%s)",
            self.run_name,
            self.tracking_uri,
            time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self._outage_since)),
            len(self._buffer),
            self.retry_every_s,
            _short(err),
            extra=self._about,
        )

    def _recovered(self) -> None:
        """The store answers again: say so, in the log and on the run."""
        assert self._outage_since is not None
        log.info(
            "%s: tracking store %s reachable again after %.0f s; the buffered metrics (at most "
            "%d points) are written",
            self.run_name,
            self.tracking_uri,
            time.time() - self._outage_since,
            self._buffered_max,
            extra=self._about,
        )
        self._outage_since = None
        self._spill_warned = False
        self._pending_tags.update(self._outage_tags())
        self._attempt_pending()

    def _outage_tags(self) -> dict[str, str]:
        tags = {OUTAGES_TAG: str(self._outages), BUFFERED_MAX_TAG: str(self._buffered_max)}
        if self._dropped:
            tags[DROPPED_POINTS_TAG] = str(self._dropped)
        return tags

    def _give_up(self, status: str) -> None:
        files = "".join(f", {p}" for p, _ in self._pending_artifacts)
        self._spool_tail()
        spooled = (
            f" (the metric points are kept in {self._spool.path}: the run's resume writes them)"
            if self._spool_used and self._spool is not None
            else ""
        )
        log.error(
            "%s: tracking store %s still unreachable; giving up: %d metric points, %d tags and "
            "%d artifacts%s were not written, and the run stays RUNNING there instead of %s%s. "
            "Its files stay in %s",
            self.run_name,
            self.tracking_uri,
            len(self._buffer),
            len(self._pending_tags),
            len(self._pending_artifacts),
            files,
            status,
            spooled,
            self.run_dir or "its run directory",
            extra=self._about,
        )
