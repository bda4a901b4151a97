"""The tests' tiny budgets (tests/budget.py): exact overrides, and a bad name refused."""

from __future__ import annotations

import pytest
from budget import TINY, budget, tiny


def test_tiny_is_the_shared_budget_and_changes_keep_the_key_order():
    assert TINY == [
        "train.total_steps=1280",
        "train.log_every=640",
        "eval.every=1280",
        "eval.episodes=2",
        "eval.trajectories=1",
        "+env.overrides.max_steps=40",
    ]
    assert tiny(steps=3200, checkpoint_every=1600, max_steps=None) == [
        "train.total_steps=3200",
        "train.log_every=640",
        "train.checkpoint_every=1600",
        "eval.every=1280",
        "eval.episodes=2",
        "eval.trajectories=1",
    ]
    assert budget(steps=2000, eval_every=2000, episodes=3, num_envs=4) == [
        "train.total_steps=2000",
        "train.num_envs=4",
        "eval.every=2000",
        "eval.episodes=3",
    ]
    assert budget() == []


def test_an_unknown_name_is_refused_with_the_allowed_ones():
    with pytest.raises(
        ValueError, match=r"unknown budget name\(s\) \['total_steps'\]; choose from \[.*'steps'"
    ):
        tiny(total_steps=5)
