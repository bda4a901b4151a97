"""Shared fixtures: small hand-made scenarios."""

from __future__ import annotations

import os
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
