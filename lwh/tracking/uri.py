"""Tracking URIs: which store a command uses, and credentials never in one (kept free of
MLflow, so config checks stay cheap)."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlsplit

#: The environment variable MLflow itself reads the tracking URI from.
TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"
#: The sqlite store a command uses when neither the config nor the environment names one.
DEFAULT_STORE_NAME = "mlflow.db"


class CredentialsInUriError(ValueError):
    """A tracking URI carries credentials (``http://user:password@host``)."""


def refuse_credentials(uri: str | None, source: str) -> None:
    """Raise :class:`CredentialsInUriError` if ``uri`` has a user part (``user:password@``, or a
    token before ``@``). The config, and with it the URI, is logged as the run's params and
    printed by Hydra; MLflow's errors repeat the URL. The message does not repeat the URI."""
    if not uri:
        return
    try:
        parts = urlsplit(uri)
        has_user = parts.username is not None or parts.password is not None
    except ValueError:  # not a URL MLflow could use either: MLflow names it
        return
    if has_user:
        raise CredentialsInUriError(
            f"{source} contains credentials (user:password@host): they would be logged with the "
            "run. Give the URI without them and the credentials in MLFLOW_TRACKING_USERNAME and "
            "MLFLOW_TRACKING_PASSWORD (or ~/.mlflow/credentials); a database URI takes them from "
            "the database's own password file (e.g. ~/.pgpass)"
        )


def resolve_tracking_uri(
    configured: str | None, launch_dir: Path, source: str = "tracking.tracking_uri"
) -> str:
    """The store a command uses: ``configured`` (the config's ``tracking.tracking_uri``, a
    ``--tracking-uri`` option) if given, else ``$MLFLOW_TRACKING_URI``, else an sqlite store
    ``mlflow.db`` in ``launch_dir`` (absolute: jobs run in other directories).

    Raises:
        CredentialsInUriError: the URI taken carries credentials; the message names where it
            came from (``source`` for ``configured``, else the environment variable).
    """
    if configured:
        refuse_credentials(configured, source)
        return configured
    env = os.environ.get(TRACKING_URI_ENV)
    if env:
        refuse_credentials(env, TRACKING_URI_ENV)
        return env
    return f"sqlite:///{(Path(launch_dir) / DEFAULT_STORE_NAME).resolve()}"
