"""The MLflow store: how it is opened and prepared, and which of its failures pass (an
outage: retried, the points kept) and which do not (a refusal: raised)."""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlsplit

import requests.exceptions
import sqlalchemy.exc
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from lwh.tracking.uri import refuse_credentials, resolve_tracking_uri

T = TypeVar("T")

#: MLflow's HTTP client settings for an http(s) store, where the environment does not set
#: them: one immediate retry and a 10 s timeout, instead of MLflow's 7 retries with
#: exponential backoff (factor 2) and 120 s, with which a dead server stalls each write for
#: about 4 minutes. The tracker retries by itself (below) and keeps what it could not write.
HTTP_CLIENT_ENV = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}
#: A write that fails transiently (sqlite busy, connection refused, HTTP 5xx) is tried this
#: often while the store is believed up, WRITE_BACKOFF_S x 3^k apart (jittered, so that
#: processes which collided do not collide again): about 2.6 s in all. A timeout is not
#: retried in place: it has already cost its time.
WRITE_ATTEMPTS = 4
WRITE_BACKOFF_S = 0.2
#: MLflow error codes of failures that may pass (HTTP 500, 503, 504, 429).
_TRANSIENT_CODES = {
    "INTERNAL_ERROR",
    "TEMPORARILY_UNAVAILABLE",
    "DEADLINE_EXCEEDED",
    "REQUEST_LIMIT_EXCEEDED",
    "RESOURCE_EXHAUSTED",
}
#: MLflow error codes of a server that refuses the credentials (HTTP 401, 403).
_REFUSED_CODES = ("UNAUTHENTICATED", "PERMISSION_DENIED")
#: Exceptions of failures that may pass; not every OSError (a missing local file is no outage).
_TRANSIENT_ERRORS = (
    ConnectionError,
    TimeoutError,
    sqlalchemy.exc.OperationalError,
    requests.exceptions.ConnectionError,
    requests.exceptions.Timeout,
)


class TrackingUnavailableError(ConnectionError):
    """The tracking store cannot be reached (at a run's start: the run cannot start)."""


def is_transient(err: BaseException) -> bool:
    """Whether ``err`` is a failure that may pass by itself: the store unreachable or timing
    out, sqlite busy ('database is locked'), an HTTP 5xx, 408 or 429. A refusal (bad value,
    401/403, a deleted run) is not."""
    if isinstance(err, TrackingUnavailableError):
        return True
    if isinstance(err, MlflowException):
        return err.error_code in _TRANSIENT_CODES
    response = getattr(err, "response", None)  # requests.HTTPError from an artifact upload
    status = getattr(response, "status_code", None)
    if isinstance(status, int):
        return status >= 500 or status in (408, 429)
    return isinstance(err, _TRANSIENT_ERRORS)


def _is_timeout(err: BaseException | None) -> bool:
    while err is not None:
        if isinstance(err, (TimeoutError, requests.exceptions.Timeout)):
            return True
        err = err.__cause__
    return False


def _short(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= 300 else text[:297] + "..."


def retry_transient(fn: Callable[..., T], *args: Any, attempts: int = WRITE_ATTEMPTS, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)``, tried up to ``attempts`` times while it fails transiently
    (:func:`is_transient`, not a timeout), with jittered exponential backoff; the last
    error is raised."""
    for k in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as err:
            if k + 1 >= attempts or not is_transient(err) or _is_timeout(err):
                raise
            time.sleep(WRITE_BACKOFF_S * 3**k * random.uniform(0.5, 1.5))
    raise AssertionError("unreachable")


def is_server(tracking_uri: str) -> bool:
    """Whether the store is an MLflow tracking server (http or https)."""
    return urlsplit(tracking_uri).scheme in ("http", "https")


def open_store(tracking_uri: str) -> MlflowClient:
    """A client of the store at ``tracking_uri``, for writing: a URI with credentials is
    refused (:class:`~lwh.tracking.uri.CredentialsInUriError`), and a tracking server gets
    :data:`HTTP_CLIENT_ENV` where the environment does not set it."""
    refuse_credentials(tracking_uri, "the tracking URI")
    if is_server(tracking_uri):
        for key, value in HTTP_CLIENT_ENV.items():
            os.environ.setdefault(key, value)
    return MlflowClient(tracking_uri=tracking_uri)


def experiment_id(client: MlflowClient, experiment: str, artifact_root: Path) -> str:
    """The experiment's id, creating it if needed. Runs started together (a launcher's
    processes) may race to create it: the loser reads the winner's. On a tracking server
    the server places the artifacts (``--artifacts-destination``); otherwise they go under
    ``artifact_root``."""
    exp = retry_transient(client.get_experiment_by_name, experiment)
    if exp is not None:
        return exp.experiment_id
    location = None
    if not is_server(client.tracking_uri):
        artifact_root.mkdir(parents=True, exist_ok=True)
        location = artifact_root.resolve().as_uri()
    try:
        return retry_transient(client.create_experiment, experiment, artifact_location=location)
    except MlflowException:
        exp = retry_transient(client.get_experiment_by_name, experiment)
        if exp is None:
            raise
        return exp.experiment_id


def prepare_store(tracking_uri: str, experiment: str, artifact_root: Path) -> str:
    """Create the store (its tables) and the experiment now, and return the experiment's id.
    Processes that open a new sqlite store at the same moment race on its schema migration;
    a launcher calls this once before it starts them, ``experiments adopt`` before it writes
    a run, and a tracker at its run's start (:func:`experiment_id`).

    Raises:
        TrackingUnavailableError: the store cannot be reached.
    """
    try:
        return experiment_id(open_store(tracking_uri), experiment, artifact_root)
    except Exception as err:
        if is_transient(err):
            raise _unreachable(tracking_uri, "cannot create the experiment", err) from err
        raise


def prepare_stores(targets: Iterable[tuple[str | None, str]], launch_dir: Path) -> None:
    """:func:`prepare_store` once for each distinct (store, experiment) of ``targets``: pairs
    of a configured tracking URI (None: the default, :func:`~lwh.tracking.uri.resolve_tracking_uri`)
    and an experiment name, as a launcher's jobs will write them; artifacts under
    ``launch_dir/mlruns``."""
    done: set[tuple[str, str]] = set()
    for configured, experiment in targets:
        uri = resolve_tracking_uri(configured, launch_dir)
        if (uri, experiment) not in done:
            prepare_store(uri, experiment, launch_dir / "mlruns")
            done.add((uri, experiment))


def _unreachable(tracking_uri: str, what: str, err: BaseException) -> TrackingUnavailableError:
    return TrackingUnavailableError(
        f"{what}: the tracking store {tracking_uri} is unreachable ({_short(err)}). Start it, "
        "point MLFLOW_TRACKING_URI (or tracking.tracking_uri) at a store that is up, or train "
        "with tracking=none"
    )
