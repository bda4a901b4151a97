"""Figures render and show what they claim."""

from __future__ import annotations

import numpy as np
import pytest

from lwh.envs import UavNavEnv
from lwh.priors import make_prior
from lwh.viz import plot_overview, plot_trajectory


def flown(env, steps=200):
    obs, info = env.reset(seed=2)
    prior = make_prior("senavo", env.params)
    path = [(*info["position"], info["speed"])]
    start = np.array([True])
    for _ in range(steps):
        mean, _ = prior(obs[None], start)
        obs, _, term, trunc, info = env.step(mean[0])
        start[:] = False
        path.append((*info["position"], info["speed"]))
        if term or trunc:
            break
    return np.array(path)


def test_trajectory_figure(tmp_path):
    env = UavNavEnv()
    path = flown(env)
    fig, (ax_map, ax_speed) = plot_trajectory(env.scenario(), path, env.params, title="SenAvo")
    assert len(ax_map.collections) >= 2  # buildings and the path
    np.testing.assert_allclose(ax_speed.lines[0].get_ydata(), path[:, 2])
    fig.savefig(tmp_path / "fig5.png")
    assert (tmp_path / "fig5.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match=r"shape \(T, 3\)"):
        plot_trajectory(env.scenario(), path[:, :2], env.params)


def test_overview_figure(tmp_path):
    env = UavNavEnv()
    env.reset(seed=0)
    fig, axes = plot_overview(env.scenario(), env.params)
    assert len(axes) == 2
    fig.savefig(tmp_path / "fig9.png")
    assert (tmp_path / "fig9.png").stat().st_size > 10_000
