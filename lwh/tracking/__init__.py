"""Experiment tracking behind a small interface; learners never import MLflow.

The package owns MLflow: :mod:`~lwh.tracking.base` (the interface, the no-op backend),
:mod:`~lwh.tracking.mlflow_tracker` (the MLflow backend),
:mod:`~lwh.tracking.store` (every client of a store: ``open_store``; ``prepare_stores``;
transient errors and retries), :mod:`~lwh.tracking.tags` (every tag name, the heartbeat
record), :mod:`~lwh.tracking.uri` (which store: ``resolve_tracking_uri``, the one default;
credentials refused), :mod:`~lwh.tracking.runs` (reading runs: the only code
that knows MLflow's schema), :mod:`~lwh.tracking.previous` (a run key's earlier runs) and
:mod:`~lwh.tracking.copy` (copying a run whole).
"""

from lwh.tracking.base import NullTracker, Tracker

__all__ = ["NullTracker", "Tracker"]
