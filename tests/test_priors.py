"""The prior policies' rules, checked on hand-made observations and on the simulator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import empty_heights

from lwh.envs import UavNavEnv, make_params
from lwh.priors import NaivePrior, SenAvoPrior, make_prior, prior_std, steer_to_target
from lwh.priors.__main__ import main as priors_main

P = make_params("paper")


def obs_for(heading_deg=0.0, goal_bearing_deg=0.0, dist_m=1000.0, speed=2.5, rays=None) -> np.ndarray:
    """One observation row built by hand (rays default to clear)."""
    o = np.ones(22)
    if rays is not None:
        for idx, value in rays.items():
            o[idx] = value
    o[9] = 2 * (dist_m / P.distance_scale_m - 0.5)
    o[10], o[11] = math.sin(math.radians(goal_bearing_deg)), math.cos(math.radians(goal_bearing_deg))
    o[12], o[13] = math.sin(math.radians(heading_deg)), math.cos(math.radians(heading_deg))
    o[14] = 2 * (speed / 50.0 - 0.5)
    return o[None, :]


def test_steer_to_target_rule():
    h = np.radians([90.0, 270.0, 10.0, 350.0, 0.0, 180.0])
    t = np.zeros(6)
    np.testing.assert_allclose(steer_to_target(h, t), [-0.5, 0.5, -10 / 180, 10 / 180, 0.0, 1.0], atol=1e-12)


def test_target_turn_and_throttle():
    prior = SenAvoPrior(P, sigma_h=0.4)
    mean, std = prior(obs_for(heading_deg=0.0, goal_bearing_deg=90.0, speed=0.0), np.array([True]))
    np.testing.assert_allclose(mean, [[0.5, 0.5]], atol=1e-6)  # e = 270 -> (360-270)/180
    np.testing.assert_allclose(std, [[0.4, 0.4]])
    mean, _ = prior(obs_for(heading_deg=45.0, goal_bearing_deg=0.0, speed=2.5), np.array([False]))
    np.testing.assert_allclose(mean, [[-0.25, 0.0]], atol=1e-6)
    mean, _ = prior(obs_for(speed=10.0), np.array([False]))
    assert mean[0, 1] == pytest.approx(-0.5)  # clip(2.5 - 10, -0.5, 0.5)
    mean, _ = prior(obs_for(speed=2.2), np.array([False]))
    assert mean[0, 1] == pytest.approx(0.3, abs=1e-5)


def test_avoidance_turn():
    prior = SenAvoPrior(P)
    # Nearest close reading on the left (index 2) -> turn right (+0.25).
    mean, _ = prior(obs_for(goal_bearing_deg=200.0, rays={2: 0.10, 6: 0.12}), np.array([False]))
    assert mean[0, 0] == pytest.approx(0.25)
    # Dead ahead (index 4) also turns right; nearest on the right (index 7) -> left.
    mean, _ = prior(obs_for(rays={4: 0.05}), np.array([False]))
    assert mean[0, 0] == pytest.approx(0.25)
    mean, _ = prior(obs_for(rays={7: 0.14, 1: 0.149}), np.array([False]))
    assert mean[0, 0] == pytest.approx(-0.25)
    # At 0.15 exactly, and for extra rays, no avoidance.
    mean, _ = prior(obs_for(goal_bearing_deg=90.0, rays={3: 0.15, 15: 0.01}), np.array([False]))
    assert mean[0, 0] == pytest.approx(0.5, abs=1e-6)


def test_naive_legs():
    prior = NaivePrior(P)
    # Goal 300 m north, 400 m east: first leg due north (target 0).
    bearing = math.degrees(math.atan2(400, 300))
    mean, _ = prior(obs_for(heading_deg=0.0, goal_bearing_deg=bearing, dist_m=500.0), np.array([True]))
    assert mean[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert not prior.east_leg[0]
    # North offset 40 m (< 50): switch to the east leg, heading error 90 -> steer +0.5.
    bearing = math.degrees(math.atan2(400, 40))
    mean, _ = prior(
        obs_for(heading_deg=0.0, goal_bearing_deg=bearing, dist_m=math.hypot(400, 40)), np.array([False])
    )
    assert prior.east_leg[0] and mean[0, 0] == pytest.approx(0.5, abs=1e-4)
    assert prior.tol_ew_m[0] == 45.0 and prior.tol_ns_m[0] == 50.0
    # Offset grows past 50 m again: back to the north leg, no shrink.
    bearing = math.degrees(math.atan2(300, -60))  # goal now south-east: fly due south
    mean, _ = prior(
        obs_for(heading_deg=90.0, goal_bearing_deg=bearing, dist_m=math.hypot(300, 60)), np.array([False])
    )
    assert not prior.east_leg[0] and mean[0, 0] == pytest.approx(0.5, abs=1e-4)  # 90 -> 180
    assert prior.tol_ew_m[0] == 45.0 and prior.tol_ns_m[0] == 50.0
    # Inside the 50 x 45 box from the east leg: north-south leg, tol_ns shrinks.
    prior(
        obs_for(goal_bearing_deg=math.degrees(math.atan2(100, 10)), dist_m=math.hypot(100, 10)),
        np.array([False]),
    )
    assert prior.east_leg[0]
    bearing = math.degrees(math.atan2(20, 10))
    prior(obs_for(goal_bearing_deg=bearing, dist_m=math.hypot(20, 10)), np.array([False]))
    assert not prior.east_leg[0] and prior.tol_ns_m[0] == 45.0 and prior.tol_ew_m[0] == 40.0
    # A new episode resets the legs and both tolerances.
    prior(obs_for(dist_m=500.0), np.array([True]))
    assert prior.tol_ns_m[0] == 50.0 and prior.tol_ew_m[0] == 50.0 and not prior.east_leg[0]


def test_naive_state_is_per_env():
    prior = NaivePrior(P)
    obs = np.concatenate([obs_for(goal_bearing_deg=0.0), obs_for(goal_bearing_deg=89.0)])
    prior(obs, np.array([True, True]))
    assert list(prior.east_leg) == [False, True]
    prior(obs[::-1], np.array([True, False]))
    assert list(prior.east_leg) == [True, False]


def test_sigma_reading_and_errors():
    assert prior_std(0.4) == 0.4
    assert prior_std(0.09, sigma_is_variance=True) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="sigma_h"):
        prior_std(-0.1)
    with pytest.raises(ValueError, match=r"unknown prior 'expert'.*naive.*senavo"):
        make_prior("expert", P)
    with pytest.raises(ValueError, match=r"shape \(N, 22\)"):
        SenAvoPrior(P)(np.zeros((2, 5)), np.array([True, True]))


@pytest.mark.parametrize("name", ["senavo", "naive"])
def test_mean_prior_steers_home_on_an_empty_map(name):
    """With no obstacles the noiseless prior must reach the goal."""
    from lwh.envs import Scenario

    env = UavNavEnv()
    obs, _ = env.reset(
        options={"scenario": Scenario(empty_heights(P), (200.0, 300.0), (2100.0, 1700.0), 2.0)}
    )
    prior = make_prior(name, P)
    start = np.array([True])
    for _ in range(2000):
        mean, _ = prior(obs[None, :], start)
        obs, r, term, trunc, info = env.step(mean[0])
        start = np.array([False])
        if term or trunc:
            break
    assert info["success"]


def test_evaluate_command_prints_json(capsys):
    assert (
        priors_main(["evaluate", "--prior", "naive", "--episodes", "20", "--seed", "3", "--num-envs", "8"])
        == 0
    )
    out = capsys.readouterr()
    result = json.loads(out.out.strip().splitlines()[-1])
    assert result["episodes"] == 20
    rates = [result[k] for k in ("success_rate", "crash_rate", "lost_rate", "timeout_rate")]
    assert sum(rates) == pytest.approx(1.0)
    lo, hi = result["success_ci95"]
    assert lo <= result["success_rate"] <= hi
    assert "episodes" in out.err  # progress went to stderr


def test_evaluate_command_rejects_bad_input(capsys):
    with pytest.raises(SystemExit):
        priors_main(["evaluate", "--prior", "expert"])
    with pytest.raises(SystemExit):
        priors_main(["evaluate", "--prior", "naive", "--episodes", "0"])
    with pytest.raises(SystemExit):
        priors_main(["evaluate", "--prior", "naive", "--sigma-h", "-1"])
    assert "sigma_h" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize(("name", "paper_rate"), [("senavo", 0.36), ("naive", 0.42)])
def test_prior_success_matches_paper(capsys, name, paper_rate):
    priors_main(["evaluate", "--prior", name, "--episodes", "1000", "--seed", "0"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lo, hi = result["success_ci95"]
    assert lo - 0.03 <= paper_rate <= hi + 0.03


def test_naive_released_variant_flies_east_west_first_and_keeps_state():
    from lwh.priors import NaiveLegs

    prior = NaivePrior(P, legs=NaiveLegs.released())
    bearing = math.degrees(math.atan2(400, 300))  # goal 400 m east, 300 m north
    prior(obs_for(goal_bearing_deg=bearing, dist_m=500.0), np.array([True]))
    assert prior.east_leg[0]
    # East offset within 50 m: north-south leg, the north-south tolerance shrinks.
    bearing = math.degrees(math.atan2(30, 300))
    prior(obs_for(goal_bearing_deg=bearing, dist_m=math.hypot(30, 300)), np.array([False]))
    assert not prior.east_leg[0] and prior.tol_ns_m[0] == 45.0
    # No reset at a new episode.
    prior(obs_for(goal_bearing_deg=bearing, dist_m=math.hypot(30, 300)), np.array([True]))
    assert prior.tol_ns_m[0] == 45.0
    with pytest.raises(ValueError, match="first_leg"):
        NaiveLegs(first_leg="diagonal")
