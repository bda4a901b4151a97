"""Experiment tracking behind a small interface; learners never import MLflow."""

from lwh.tracking.base import NullTracker, Tracker

__all__ = ["NullTracker", "Tracker"]
