"""Bad input raises a clear error naming the problem."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import empty_heights, with_obstacle

import lwh.envs  # noqa: F401
from lwh.envs import Scenario, UavNavEnv, UavNavVectorEnv, make_params


def test_step_before_reset():
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        UavNavEnv().step(np.zeros(2))
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        UavNavVectorEnv(3).step(np.zeros((3, 2)))


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), np.zeros(1)])
def test_wrong_action_shape(action):
    env = UavNavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(action)


def test_wrong_vector_action_shape():
    env = UavNavVectorEnv(4)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.step(np.zeros((3, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions(bad):
    env = UavNavVectorEnv(2)
    env.reset(seed=0)
    before = env.batch.position.copy()
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([[0.0, 0.0], [bad, 0.0]]))
    np.testing.assert_array_equal(env.batch.position, before)  # nothing advanced


def test_unknown_preset_and_reward_list_valid_names():
    with pytest.raises(ValueError, match=r"unknown preset 'papr'.*gymuav_v1.*paper.*paper_text"):
        UavNavEnv(preset="papr")
    with pytest.raises(ValueError, match=r"unknown reward scheme 'spars'.*dense.*gymuav_sparse.*sparse"):
        gym.make("lwh/UavNav-v0", reward="spars")
    with pytest.raises(ValueError, match=r"unknown simulator parameter\(s\) \['radius'\]"):
        UavNavEnv(radius=3.0)
    with pytest.raises(ValueError, match="render_mode"):
        UavNavEnv(render_mode="human")
    with pytest.raises(ValueError, match="autoreset_mode"):
        UavNavVectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        UavNavVectorEnv(0)


def test_bad_preset_values():
    with pytest.raises(ValueError, match="period_m"):
        make_params("paper", period_m=-1.0)
    with pytest.raises(ValueError, match="radius_m \\+ clearance_m"):
        make_params("paper", radius_m=95.0)
    with pytest.raises(ValueError, match="min_start_goal_m"):
        make_params("paper", min_start_goal_m=1e6)


def test_scenario_with_wrong_grid_shape(paper):
    sc = Scenario(np.zeros((15, 15)), (300.0, 400.0), (900.0, 900.0), 0.0)
    with pytest.raises(ValueError, match=r"shape \(143, 143\).*got \(15, 15\)"):
        UavNavEnv().reset(options={"scenario": sc})


def test_scenario_with_nan_heights(paper):
    heights = empty_heights(paper)
    heights[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        UavNavEnv().reset(options={"scenario": Scenario(heights, (300.0, 400.0), (900.0, 900.0), 0.0)})


@pytest.mark.parametrize(
    ("start", "goal", "match"),
    [
        ((990.0, 950.0), (300.0, 300.0), "start .* inside an obstacle"),
        ((300.0, 300.0), (1030.0, 990.0), "goal .* inside an obstacle"),
        ((-5.0, 300.0), (900.0, 900.0), "start .* outside the task area"),
        ((300.0, 300.0), (900.0, 2701.0), "goal .* outside the task area"),
        ((np.nan, 300.0), (900.0, 900.0), "start must be two finite numbers"),
    ],
)
def test_scenario_with_bad_endpoints(paper, start, goal, match):
    heights = with_obstacle(paper, [(5, 5)])
    env = UavNavEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(options={"scenario": Scenario(heights, start, goal, 0.0)})


def test_scenario_with_bad_speed_or_heading(paper):
    heights = empty_heights(paper)
    with pytest.raises(ValueError, match="speed"):
        UavNavEnv().reset(options={"scenario": Scenario(heights, (300.0, 300.0), (900.0, 900.0), 0.0, 60.0)})
    with pytest.raises(ValueError, match="heading"):
        UavNavEnv().reset(options={"scenario": Scenario(heights, (300.0, 300.0), (900.0, 900.0), np.inf)})


def test_vector_reset_options_are_checked(paper):
    env = UavNavVectorEnv(2)
    with pytest.raises(ValueError, match="got 1 scenarios for 2 envs"):
        sc = Scenario(empty_heights(paper), (300.0, 300.0), (900.0, 900.0), 0.0)
        env.reset(options={"scenarios": [sc]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"scenario": None})
    with pytest.raises(ValueError, match="first reset"):
        env.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(ValueError, match="seeds for"):
        env.reset(seed=[1, 2, 3])


def test_bad_scenario_leaves_running_envs_untouched(paper):
    env = UavNavVectorEnv(2)
    env.reset(seed=0)
    before = env.batch.goal.copy()
    bad = Scenario(np.zeros((3, 3)), (300.0, 300.0), (900.0, 900.0), 0.0)
    with pytest.raises(ValueError):
        env.reset(options={"scenarios": [bad, bad]})
    np.testing.assert_array_equal(env.batch.goal, before)
