"""Tracking URIs: credentials never go in one (kept free of MLflow, so config checks stay cheap)."""

from __future__ import annotations

from urllib.parse import urlsplit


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
