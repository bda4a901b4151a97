"""The tracker interface and the no-op backend."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol


class Tracker(Protocol):
    """Params, metrics against a step, artifacts, close."""

    run_id: str | None

    def log_params(self, params: dict[str, Any]) -> None:
        """Record the run's parameters (once)."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Record metrics at ``step`` (buffered; written in batches)."""

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        """Copy a file into the run's artifacts."""

    def set_tags(self, tags: dict[str, str]) -> None:
        """Record tags (a failure's message, say)."""

    def log_dataset(self, name: str, digest: str, source: str, profile: dict[str, Any], context: str) -> None:
        """Record a dataset the run used (demonstrations, say), by name and content digest."""

    def flush(self) -> None:
        """Write buffered metrics now."""

    def close(self, status: str = "FINISHED") -> None:
        """Flush and mark the run FINISHED, FAILED or KILLED."""


class NullTracker:
    """Tracks nothing (``tracking=none``)."""

    run_id: str | None = None

    def log_params(self, params: dict[str, Any]) -> None:
        """Ignore."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Ignore."""

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        """Ignore."""

    def set_tags(self, tags: dict[str, str]) -> None:
        """Ignore."""

    def log_dataset(self, name: str, digest: str, source: str, profile: dict[str, Any], context: str) -> None:
        """Ignore."""

    def flush(self) -> None:
        """Nothing buffered."""

    def close(self, status: str = "FINISHED") -> None:
        """Nothing to close."""
