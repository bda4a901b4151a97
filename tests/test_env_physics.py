"""Exact checks of the simulator's physics: range finders, one dynamics step, each ending."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import empty_heights, with_obstacle

from lwh.envs import UavNavEnv

# Cell (5, 5) of the paper preset is centred at (990, 990).
CENTRE = np.array([990.0, 990.0])


def reset_env(sc, **kw) -> tuple[UavNavEnv, np.ndarray]:
    env = UavNavEnv(**kw)
    obs, _ = env.reset(options={"scenario": sc})
    return env, obs


def test_ray_straight_ahead_reads_distance_to_surface(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    sc = make_scenario(heights, CENTRE - (0.0, 90.0), (200.0, 200.0), heading=0.0)
    _, obs = reset_env(sc)
    assert obs[4] == pytest.approx(0.30, abs=1e-6)  # 90 m to the axis, 60 m radius
    # Ray at +22.5 degrees: t = d cos a - sqrt(r^2 - d^2 sin^2 a).
    a = math.pi / 8
    expected = (90 * math.cos(a) - math.sqrt(60**2 - (90 * math.sin(a)) ** 2)) / 100
    assert obs[5] == pytest.approx(expected, abs=1e-6)
    assert obs[3] == pytest.approx(expected, abs=1e-6)  # symmetric ray on the left
    # Rays at +-45 degrees and wider miss (90 sin 45 = 63.6 > 60); the rear ray sees nothing.
    assert obs[0] == obs[1] == obs[2] == obs[6] == obs[7] == obs[8] == 1.0
    assert obs[21] == 1.0


def test_ray_to_the_right_and_extra_rays(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    # Obstacle 80 m due east, UAV heading north: the +90 degree basic ray (index 8) hits.
    sc = make_scenario(heights, CENTRE - (80.0, 0.0), (200.0, 200.0), heading=0.0)
    _, obs = reset_env(sc)
    assert obs[8] == pytest.approx(0.20, abs=1e-6)
    assert obs[0] == 1.0
    # Heading south: the obstacle is now on the left (-90, index 0).
    sc = make_scenario(heights, CENTRE - (80.0, 0.0), (200.0, 200.0), heading=math.pi)
    _, obs = reset_env(sc)
    assert obs[0] == pytest.approx(0.20, abs=1e-6)
    # Heading east: extra rays +-3pi/16 (indices 15.. order -12,-3,-1,1,3,12,16).
    sc = make_scenario(heights, CENTRE - (80.0, 0.0), (200.0, 200.0), heading=math.pi / 2)
    _, obs = reset_env(sc)
    a = 3 * math.pi / 16
    expected = (80 * math.cos(a) - math.sqrt(60**2 - (80 * math.sin(a)) ** 2)) / 100
    assert obs[16] == pytest.approx(expected, abs=1e-6)
    assert obs[19] == pytest.approx(expected, abs=1e-6)
    assert obs[17] == obs[18]  # -pi/16 and +pi/16 are symmetric
    assert obs[21] == 1.0  # the ray behind (pi) points west, away from it


def test_low_buildings_and_far_obstacles_are_invisible(paper, make_scenario):
    # Height exactly at the altitude is not an obstacle ("height > H").
    heights = with_obstacle(paper, [(5, 5)], height=paper.altitude_m)
    sc = make_scenario(heights, CENTRE - (0.0, 80.0), (200.0, 200.0), heading=0.0)
    _, obs = reset_env(sc)
    assert np.all(obs[:9] == 1.0) and np.all(obs[15:] == 1.0)
    # An obstacle whose surface is 101 m away is out of the 100 m scope.
    heights = with_obstacle(paper, [(5, 5)])
    sc = make_scenario(heights, CENTRE - (0.0, 161.0), (200.0, 200.0), heading=0.0)
    _, obs = reset_env(sc)
    assert obs[4] == 1.0


def test_observation_layout(paper, make_scenario):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (600.0, 800.0), heading=math.pi / 6, speed=20.0)
    _, obs = reset_env(sc)
    d = 500.0
    assert obs[9] == pytest.approx(2 * (d / (math.sqrt(2) * 180 * 15) - 0.5), abs=1e-6)
    assert obs[10] == pytest.approx(0.6, abs=1e-6)  # east offset 300 / 500
    assert obs[11] == pytest.approx(0.8, abs=1e-6)  # north offset 400 / 500
    assert obs[12] == pytest.approx(0.5, abs=1e-6)
    assert obs[13] == pytest.approx(math.sqrt(3) / 2, abs=1e-6)
    assert obs[14] == pytest.approx(2 * (20 / 50 - 0.5), abs=1e-6)
    assert obs.dtype == np.float32 and obs.shape == (22,)


def test_one_dynamics_step_by_hand(paper, make_scenario):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (2000.0, 2000.0), heading=0.0, speed=10.0)
    env, _ = reset_env(sc)
    _, reward, term, trunc, info = env.step(np.array([0.5, 0.5]))
    heading = math.pi / 8
    speed = 10 + 2 * 0.5 * -math.tanh(0.5 * (10 - 50))
    assert info["heading"] == pytest.approx(heading, abs=1e-12)
    assert info["speed"] == pytest.approx(speed, abs=1e-12)
    np.testing.assert_allclose(
        info["position"], [300 + speed * math.sin(heading), 400 + speed * math.cos(heading)], atol=1e-9
    )
    assert (reward, term, trunc) == (0.0, False, False)
    # Braking, a left turn past north wraps to [0, 2 pi), and clipping of the action.
    _, _, _, _, info = env.step(np.array([-3.0, -0.5]))
    assert info["heading"] == pytest.approx(heading - math.pi / 4 + 2 * math.pi, abs=1e-12)
    assert info["speed"] == pytest.approx(speed - math.tanh(0.5 * speed), abs=1e-12)


def test_speed_stays_in_range(paper, make_scenario):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (2000.0, 2000.0), speed=49.0)
    env, _ = reset_env(sc)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.0, 1.0]))
        assert 0.0 <= info["speed"] <= 50.0
    for _ in range(40):
        _, _, _, _, info = env.step(np.array([0.0, -1.0]))
        assert 0.0 <= info["speed"] <= 50.0
    assert info["speed"] < 1e-6


def test_success(paper, make_scenario):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (300.0, 425.0), heading=0.0, speed=16.0)
    env, _ = reset_env(sc)
    _, reward, term, trunc, info = env.step(np.array([0.0, 0.0]))
    assert (reward, term, trunc) == (1.0, True, False)
    assert info["success"] and not info["crash"] and not info["lost"]
    with pytest.raises(Exception, match="reset"):
        env.step(np.array([0.0, 0.0]))


def test_crash_stops_at_contact(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    sc = make_scenario(heights, CENTRE - (0.0, 80.0), (200.0, 200.0), heading=0.0, speed=30.0)
    env, _ = reset_env(sc)
    _, reward, term, trunc, info = env.step(np.array([0.0, 0.0]))
    assert (reward, term, trunc) == (0.0, True, False)
    assert info["crash"] and not info["success"]
    # Stops where it comes within radius + clearance = 61 m of the axis.
    np.testing.assert_allclose(info["position"], CENTRE - (0.0, 61.0), atol=1e-9)


def test_grazing_segment_crashes_only_within_keep_out(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    # Flying north past the axis at 61.5 m lateral distance: no crash; at 60.5 m: crash.
    for lateral, crash in ((61.5, False), (60.5, True)):
        sc = make_scenario(heights, CENTRE - (lateral, 100.0), (200.0, 200.0), heading=0.0, speed=50.0)
        env, _ = reset_env(sc)
        crashed = False
        for _ in range(5):
            _, _, term, _, info = env.step(np.array([0.0, 0.0]))
            crashed |= info["crash"]
            if term:
                break
        assert crashed == crash


def test_success_wins_over_crash(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    goal = CENTRE - (0.0, 61.0 + 5.0)  # 5 m short of the contact point
    sc = make_scenario(heights, CENTRE - (0.0, 80.0), tuple(goal), heading=0.0, speed=30.0)
    env, _ = reset_env(sc)
    _, reward, term, _, info = env.step(np.array([0.0, 0.0]))
    assert term and reward == 1.0 and info["success"] and not info["crash"]


def test_lost(paper, make_scenario):
    sc = make_scenario(
        empty_heights(paper), (100.0, 100.0), (2600.0, 2600.0), heading=1.25 * math.pi, speed=50.0
    )
    env, _ = reset_env(sc)
    start = np.hypot(2500.0, 2500.0)
    steps_needed = math.ceil((10_000 - start) / 50.0)
    for k in range(1, 400):
        _, reward, term, trunc, info = env.step(np.array([0.0, 1.0]))
        if term:
            break
    assert info["lost"] and not info["crash"] and reward == 0.0 and not trunc
    assert k == steps_needed


def test_time_limit(paper, make_scenario):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (2000.0, 2000.0))
    env = UavNavEnv(max_steps=5)
    env.reset(options={"scenario": sc})
    for k in range(5):
        _, _, term, trunc, info = env.step(np.array([0.0, 0.0]))
        assert not term
        assert trunc == (k == 4) == info["time_limit"]


def test_outside_the_padded_grid_there_are_no_buildings(make_scenario):
    env = UavNavEnv(pad_cells=0)
    p = env.params
    heights = np.full((p.grid_size, p.grid_size), 500.0)
    heights[0, 0] = heights[14, 14] = 0.0  # clear corner cells for the start and the goal
    sc = make_scenario(heights, (90.0, 20.0), (2600.0, 2600.0), heading=math.pi, speed=30.0)
    env.reset(options={"scenario": sc})
    _, _, term, _, info = env.step(np.array([0.0, 0.0]))
    assert not term and info["position"][1] < 0.0
    _, _, term, _, info = env.step(np.array([0.0, 0.0]))
    assert not info["crash"]


@pytest.mark.parametrize(
    ("reward", "expected"),
    [("sparse", 1.0), ("gymuav_sparse", 50.0 - 0.03 - 0.001 * math.hypot(0.0, 0.0))],
)
def test_reward_on_success(paper, make_scenario, reward, expected):
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (300.0, 425.0), heading=0.0, speed=16.0)
    env = UavNavEnv(reward=reward)
    env.reset(options={"scenario": sc})
    assert env.step(np.array([0.0, 0.0]))[1] == pytest.approx(expected, abs=1e-12)


def test_gymuav_sparse_reward_on_crash_and_step(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    sc = make_scenario(heights, CENTRE - (0.0, 200.0), (200.0, 200.0), heading=0.0, speed=30.0)
    env = UavNavEnv(reward="gymuav_sparse")
    env.reset(options={"scenario": sc})
    r = env.step(np.array([0.6, -0.8]))[1]  # a free step, |a| = 1
    assert r == pytest.approx(-0.03 - 0.001, abs=1e-12)
    env.reset(options={"scenario": make_scenario(heights, CENTRE - (0.0, 80.0), (200.0, 200.0), speed=30.0)})
    r = env.step(np.array([0.0, 0.0]))[1]
    assert r == pytest.approx(-50.0 - 0.03, abs=1e-12)


def test_dense_reward_terms(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    # Free step north, 20 m toward a goal due north; no obstacle within 10 m.
    sc = make_scenario(empty_heights(paper), (300.0, 400.0), (300.0, 1400.0), heading=0.0, speed=20.0)
    env = UavNavEnv(reward="dense")
    env.reset(options={"scenario": sc})
    r = env.step(np.array([0.0, 0.0]))[1]
    assert r == pytest.approx(1.0 * 20.0 - 1.0, abs=1e-9)
    # End 6 m from an obstacle surface (66 m from the axis): r_o = 0.06 - 0.10.
    sc = make_scenario(heights, CENTRE - (0.0, 86.0), (200.0, 200.0), heading=0.0, speed=20.0)
    env.reset(options={"scenario": sc})
    _, r, term, _, _ = env.step(np.array([0.0, 0.0]))
    start_d = np.hypot(*(CENTRE - (0.0, 86.0) - 200.0))
    end_d = np.hypot(*(CENTRE - (0.0, 66.0) - 200.0))
    assert not term
    assert r == pytest.approx((start_d - end_d) + 10.0 * (0.06 - 0.10) - 1.0, abs=1e-6)


def test_dense_printed_rewards_distance(paper, make_scenario):
    heights = with_obstacle(paper, [(5, 5)])
    sc = make_scenario(heights, CENTRE - (0.0, 86.0), (200.0, 200.0), heading=0.0, speed=20.0)
    rewards = {}
    for scheme in ("dense", "dense_printed"):
        env = UavNavEnv(reward=scheme)
        env.reset(options={"scenario": sc})
        rewards[scheme] = env.step(np.array([0.0, 0.0]))[1]
    # Penalty form: 10 * (0.06 - 0.1); printed form: 10 * max(0.06 - 0.1, 0) = 0.
    assert rewards["dense_printed"] - rewards["dense"] == pytest.approx(0.4, abs=1e-6)
