"""Shared fixtures: small hand-made scenarios; new sqlite MLflow stores made in milliseconds."""

from __future__ import annotations

import os
import sqlite3
import tempfile
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import torch
from running import stop_leftovers

from lwh.envs import Scenario, make_params

# One torch thread, as training runs (train.torch_threads=1): results are then reproducible
# to the bit, and a busy second core does not stall OpenMP barriers.
torch.set_num_threads(1)
os.environ.setdefault("LWH_EXPERIMENTS", str(Path(__file__).resolve().parents[1] / "experiments"))


def _replay_mlflow_schema() -> None:
    """MLflow makes each new sqlite store by creating its tables and running its alembic
    migrations: seconds per store, most of a tiny run's time, paid by dozens of tests. In
    this process the schema they produce (tables, indexes, the alembic revision) is made
    once, by MLflow itself, and replayed into each new sqlite store (milliseconds). The
    store is the one MLflow makes (its schema check still runs); run.py subprocesses and
    mlflow servers still migrate their own (the e2e tests)."""
    import mlflow.store.db.utils as db_utils
    import sqlalchemy

    migrate = db_utils._initialize_tables
    script: list[str] = []

    def initialize_tables(engine: sqlalchemy.engine.Engine) -> None:
        if engine.dialect.name != "sqlite" or engine.url.database in (None, "", ":memory:"):
            return migrate(engine)
        if not script:
            with tempfile.TemporaryDirectory() as folder:
                template = sqlalchemy.create_engine(f"sqlite:///{folder}/template.db")
                migrate(template)
                template.dispose()
                with closing(sqlite3.connect(f"{folder}/template.db")) as db:
                    script.append("\n".join(db.iterdump()))
        raw = engine.raw_connection()
        try:
            raw.driver_connection.executescript(script[0])
        finally:
            raw.close()

    db_utils._initialize_tables = initialize_tables


_replay_mlflow_schema()


def empty_heights(params) -> np.ndarray:
    """A grid with no obstacles at all (every building at 0 m)."""
    return np.zeros((params.grid_size, params.grid_size))


def with_obstacle(params, cells: list[tuple[int, int]], height: float = 200.0) -> np.ndarray:
    """An empty grid with obstacle buildings in the given task cells (i east, j north)."""
    heights = empty_heights(params)
    for i, j in cells:
        heights[i + params.pad_cells, j + params.pad_cells] = height
    return heights


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the groups (before 3.9 in this hook)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under ``pytest -n N --dist loadgroup`` (``make test``), the tests of a module that
    share a module-scoped fixture (a tracking server, a store with a sweep in it) run on one
    worker, so that the fixture is built once, not once per worker."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = [d[-1] for d in info.name2fixturedefs.values() if d] if info is not None else []
        if any(d.scope != "function" and d.func.__module__ == item.module.__name__ for d in defs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(autouse=True)
def _no_leftover_runs():
    """A background ``run.py`` that a failed test left training is killed after it."""
    yield
    stop_leftovers()


@pytest.fixture
def paper():
    return make_params("paper")


@pytest.fixture
def make_scenario():
    def _make(heights, start, goal, heading=0.0, speed=0.0):
        return Scenario(heights, tuple(start), tuple(goal), heading, speed)

    return _make
