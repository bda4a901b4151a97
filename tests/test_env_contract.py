"""The gymnasium contract: registration, checker, seeding, autoreset, vector == single."""

from __future__ import annotations

import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import lwh.envs  # noqa: F401 - registers lwh/UavNav-v0
from lwh.envs import PRESETS, UavNavEnv, UavNavVectorEnv, sample_task


def rollout(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.copy(), np.copy(r), np.copy(term), np.copy(trunc)))
    return out


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_env_checker_passes(preset):
    check_env(gym.make("lwh/UavNav-v0", preset=preset).unwrapped)
    check_env(gym.make("lwh/UavNav-v0", preset=preset, render_mode="rgb_array").unwrapped)


def test_registered_ids():
    env = gym.make("lwh/UavNav-v0", preset="gymuav_v1", reward="dense")
    assert env.unwrapped.params.num_cells == 8 and env.unwrapped.batch.reward_name == "dense"
    vec = gym.make_vec(
        "lwh/UavNav-v0", num_envs=8, vectorization_mode="vector_entry_point", preset="paper_text"
    )
    assert isinstance(vec.unwrapped, UavNavVectorEnv) and vec.num_envs == 8
    obs, _ = vec.reset(seed=3)
    assert obs.shape == (8, 22)
    assert vec.unwrapped.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


def test_same_seed_same_trajectories_and_different_seeds_differ():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(300, 32, 2))
    runs = []
    for seed in (7, 7, 8):
        env = UavNavVectorEnv(32)
        obs, _ = env.reset(seed=seed)
        runs.append([obs] + [o for o, *_ in rollout(env, actions)])
    np.testing.assert_array_equal(np.stack(runs[0]), np.stack(runs[1]))
    assert not np.array_equal(runs[0][0], runs[2][0])


def test_single_env_seed_reproduces_tasks():
    env = UavNavEnv()
    first = [env.reset(seed=11)[0] for _ in range(2)]
    np.testing.assert_array_equal(first[0], first[1])
    a = env.reset(seed=11)[0]
    b = env.reset()[0]  # continues the stream: a new task
    assert not np.array_equal(a, b)


def test_each_env_has_its_own_stream():
    env = UavNavVectorEnv(4)
    obs, _ = env.reset(seed=0)
    assert len({tuple(o) for o in obs}) == 4
    # Env i of a vector env seeded s runs the tasks of a single env seeded s + i.
    for i in range(4):
        single = UavNavEnv()
        np.testing.assert_array_equal(single.reset(seed=i)[0], obs[i])


def test_vector_env_equals_single_envs_on_same_scenarios():
    n = 6
    rng = np.random.default_rng(5)
    scenarios = [sample_task(rng, PRESETS["paper"]) for _ in range(n)]
    vec = UavNavVectorEnv(n, autoreset_mode=AutoresetMode.DISABLED)
    v_obs, _ = vec.reset(options={"scenarios": scenarios})
    singles = [UavNavEnv() for _ in range(n)]
    s_obs = [env.reset(options={"scenario": sc})[0] for env, sc in zip(singles, scenarios, strict=True)]
    np.testing.assert_array_equal(v_obs, np.stack(s_obs))
    alive = np.ones(n, dtype=bool)
    for _ in range(400):
        actions = rng.uniform(-1, 1, size=(n, 2))
        actions[~alive] = 0.0
        if not alive.any():
            break
        v_obs, v_r, v_term, v_trunc, v_info = vec.step(actions)
        for i in np.flatnonzero(alive):
            obs, r, term, trunc, info = singles[i].step(actions[i])
            np.testing.assert_array_equal(v_obs[i], obs)
            assert (v_r[i], v_term[i], v_trunc[i]) == (r, term, trunc)
            np.testing.assert_array_equal(v_info["position"][i], info["position"])
            for key in ("success", "crash", "lost"):
                assert v_info[key][i] == info[key]
        done = v_term | v_trunc
        if done.any():
            # DISABLED: finished envs must be reset before stepping again; park them.
            park = done & alive
            alive &= ~done
            vec.reset(options={"reset_mask": park, "scenarios": [scenarios[i] for i in np.flatnonzero(park)]})


def test_same_step_autoreset():
    env = UavNavVectorEnv(64, autoreset_mode="SameStep")
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (64, 2)))
        done = term | trunc
        if done.any():
            break
    assert done.any()
    assert np.array_equal(info["_final_obs"], done)
    i = int(np.flatnonzero(done)[0])
    # The returned observation is the new episode's first; the final one is kept aside.
    assert env.batch.steps[i] == 0
    np.testing.assert_array_equal(obs[i], env.batch.observation()[i])
    assert not np.array_equal(info["final_obs"][i], obs[i])
    # info describes the step that ended (the crash position), not the new start.
    assert info["crash"][i] or info["success"][i] or info["lost"][i] or info["time_limit"][i]


def test_next_step_autoreset():
    env = UavNavVectorEnv(64, autoreset_mode=AutoresetMode.NEXT_STEP)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(200):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, (64, 2)))
        done = term | trunc
        if done.any():
            break
    obs, reward, term2, trunc2, info = env.step(rng.uniform(-1, 1, (64, 2)))
    assert np.all(reward[done] == 0.0) and not term2[done].any() and not trunc2[done].any()
    assert np.all(env.batch.steps[done] == 0)
    np.testing.assert_array_equal(info["position"][done], env.batch.start[done])


def test_disabled_autoreset_requires_reset_mask():
    env = UavNavVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED, max_steps=1)
    env.reset(seed=0)
    env.step(np.zeros((2, 2)))
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        env.step(np.zeros((2, 2)))
    env.reset(options={"reset_mask": np.array([True, True])})
    env.step(np.zeros((2, 2)))


def test_scenario_round_trip_replays_the_episode():
    env = UavNavEnv()
    env.reset(seed=4)
    sc = env.scenario()
    actions = np.random.default_rng(1).uniform(-1, 1, (50, 2))
    first = rollout_single(env, actions)
    env.reset(options={"scenario": sc})
    second = rollout_single(env, actions)
    assert first == second


def rollout_single(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append((obs.tobytes(), r, term, trunc))
        if term or trunc:
            break
    return out


def test_render_rgb_array():
    env = UavNavEnv(render_mode="rgb_array")
    env.reset(seed=0)
    sc = env.scenario()
    heights = sc.heights.copy()
    heights[heights > 100] = 0.0  # leave the obstacles of the drawing test to a second frame
    env.reset(options={"scenario": type(sc)(heights, sc.start, sc.goal, sc.heading)})
    for _ in range(30):
        env.step(np.array([0.0, 1.0]))
    assert (env.render() == (240, 140, 20)).all(axis=-1).any()  # the path flown
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert (frame == (90, 90, 100)).all(axis=-1).any()  # obstacles drawn
    vec = UavNavVectorEnv(3, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 3 and frames[0].shape == (480, 480, 3)


def test_memory_at_4096_envs_is_small():
    tracemalloc.start()
    env = UavNavVectorEnv(4096)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros((4096, 2)))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 1 << 30
    # Scenario grids are stored only when scenarios are placed; still under 1 GiB.
    assert env.batch.terrain._grid is None


def test_procedural_heights_are_uniform_levels():
    p = PRESETS["paper"]
    rng = np.random.default_rng(0)
    heights = np.concatenate([sample_task(rng, p).heights.ravel() for _ in range(20)])
    levels = np.round((heights - 30.0) / 23.0).astype(int)
    counts = np.bincount(levels, minlength=10)[1:]
    assert counts.sum() == heights.size and np.all(np.bincount(levels)[:1] == 0)
    expected = heights.size / 9
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 26.1  # 99.9% quantile, 8 degrees of freedom
    # About 6/9 of the cells are obstacles (heights 122..237 m > 100 m).
    assert abs((heights > 100).mean() - 6 / 9) < 0.005
