"""The episode runner: exact counts, fixed task sets, the Wilson interval."""

from __future__ import annotations

import numpy as np
import pytest

from lwh.envs import make_params
from lwh.runs.rollout import run_episodes, wilson_interval

P = make_params("paper")


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(36, 100)
    assert lo == pytest.approx(0.27271, abs=1e-5) and hi == pytest.approx(0.45764, abs=1e-5)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_runs_exactly_the_requested_episodes_on_fixed_tasks():
    def forward(obs, start):
        return np.tile([0.0, 1.0], (obs.shape[0], 1))

    def turning(obs, start):
        return np.tile([0.3, 0.2], (obs.shape[0], 1))

    a = run_episodes(forward, P, 37, seed=5, num_envs=8, record=3)
    b = run_episodes(turning, P, 37, seed=5, num_envs=8, record=3)
    assert a.episodes == b.episodes == 37
    assert np.all(a.success | a.crash | a.lost | a.timeout)
    # The same tasks whatever the policy: each episode starts where the other one did.
    for ta, tb in zip(a.trajectories, b.trajectories, strict=True):
        np.testing.assert_array_equal(ta[0], tb[0])
    assert len(a.trajectories) == 3 and a.trajectories[0].shape[1] == 3
    assert a.trajectories[0].shape[0] == a.lengths[0] + 1
