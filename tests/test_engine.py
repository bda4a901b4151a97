"""The torch engine of the simulator and the priors against the numpy one, and engine selection."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import lwh.envs  # noqa: F401 - registers lwh/UavNav-v0
from lwh.engine import Engine, cuda_devices, resolve_engine
from lwh.envs import PRESETS, UavNavVectorEnv, sample_task
from lwh.priors import NaiveLegs, make_prior

NO_GPU = not cuda_devices()


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    # Mostly forward flight with random steering, so that episodes meet obstacles.
    return np.column_stack((rng.uniform(-0.6, 0.6, n), rng.uniform(-0.3, 1.0, n)))


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_torch_simulator_equals_numpy_over_10000_steps(preset):
    n, steps = 32, 320  # 10,240 env steps, hundreds of episodes ended and reset
    envs = [UavNavVectorEnv(n, preset=preset, reward="dense", engine=e) for e in ("numpy", "torch")]
    (obs_np, _), (obs_t, _) = (env.reset(seed=5) for env in envs)
    assert isinstance(obs_t, torch.Tensor) and obs_t.dtype == torch.float32
    np.testing.assert_allclose(obs_t.numpy(), obs_np, atol=1e-5)
    rng = np.random.default_rng(3)
    ended = 0
    for _ in range(steps):
        act = _actions(rng, n)
        a, b = envs[0].step(act), envs[1].step(torch.as_tensor(act))
        # Observation: rays, goal distance and bearing, heading, speed.
        np.testing.assert_allclose(b[0].numpy(), a[0], atol=1e-5)
        np.testing.assert_allclose(b[1].numpy(), a[1], atol=1e-5)  # dense rewards
        for key in ("position", "heading", "speed"):
            np.testing.assert_allclose(b[4][key].numpy(), a[4][key], atol=1e-5)
        for key in ("success", "crash", "lost", "time_limit"):
            np.testing.assert_array_equal(b[4][key].numpy(), a[4][key])
        np.testing.assert_array_equal(b[2].numpy(), a[2])
        np.testing.assert_array_equal(b[3].numpy(), a[3])
        if "final_obs" in a[4]:
            np.testing.assert_allclose(b[4]["final_obs"].numpy(), a[4]["final_obs"], atol=1e-5)
        ended += int((a[2] | a[3]).sum())
    assert ended > 100  # the comparison went through many resets


@pytest.mark.parametrize("reward", ["sparse", "gymuav_sparse", "dense_printed"])
def test_torch_rewards_equal_numpy(reward):
    envs = [UavNavVectorEnv(16, reward=reward, engine=e) for e in ("numpy", "torch")]
    for env in envs:
        env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(200):
        act = _actions(rng, 16)
        a, b = envs[0].step(act), envs[1].step(act)
        assert b[1].dtype == torch.float64
        np.testing.assert_allclose(b[1].numpy(), a[1], atol=1e-9)


def test_torch_placed_scenarios_and_checkpoint_round_trip():
    p = PRESETS["paper"]
    rng = np.random.default_rng(8)
    scenarios = [sample_task(rng, p) for _ in range(4)]
    envs = [UavNavVectorEnv(4, engine=e, autoreset_mode="Disabled") for e in ("numpy", "torch")]
    obs = [env.reset(options={"scenarios": scenarios})[0] for env in envs]
    np.testing.assert_allclose(obs[1].numpy(), obs[0], atol=1e-5)
    for _ in range(5):
        act = np.tile([[0.1, 0.8]], (4, 1))
        a, b = envs[0].step(act), envs[1].step(act)
        np.testing.assert_allclose(b[0].numpy(), a[0], atol=1e-5)
    assert envs[1].scenario(2).start == scenarios[2].start
    # A torch batch's checkpoint is numpy arrays, and a numpy batch continues from it.
    env_t = UavNavVectorEnv(8, engine="torch")
    env_t.reset(seed=2)
    for _ in range(30):
        env_t.step(np.tile([[0.2, 1.0]], (8, 1)))
    state = env_t.batch.state_dict()
    assert all(isinstance(v, np.ndarray) for k, v in state.items() if k != "rngs")
    env_n = UavNavVectorEnv(8)
    env_n.reset(seed=0)
    env_n.batch.load_state_dict(state)
    for _ in range(50):
        act = np.tile([[-0.3, 0.9]], (8, 1))
        a, b = env_n.step(act), env_t.step(act)
        np.testing.assert_allclose(b[0].numpy(), a[0], atol=1e-5)


def test_gym_make_takes_engine_and_device():
    env = gym.make("lwh/UavNav-v0", preset="paper", engine="torch", device="cpu")
    obs, info = env.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.shape == (22,)
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.5]))
    assert isinstance(obs, torch.Tensor)
    assert set(info) == {"position", "heading", "speed", "success", "crash", "lost", "time_limit"}
    sc = sample_task(np.random.default_rng(4), PRESETS["paper"])
    obs, _ = env.reset(options={"scenario": sc})
    ref, _ = gym.make("lwh/UavNav-v0", preset="paper").reset(options={"scenario": sc})
    np.testing.assert_allclose(obs.numpy(), ref, atol=1e-5)
    vec = gym.make_vec("lwh/UavNav-v0", num_envs=3, vectorization_mode="vector_entry_point", engine="torch")
    obs, _ = vec.reset(seed=1)
    assert isinstance(obs, torch.Tensor) and obs.shape == (3, 22)


@pytest.mark.parametrize("name", ["senavo", "naive", "naive_released"])
def test_torch_priors_equal_numpy(name):
    p = PRESETS["paper"]

    def prior():
        if name == "naive_released":
            return make_prior("naive", p, 0.2, True, NaiveLegs.released())
        return make_prior(name, p, 0.3)

    priors = [prior(), prior()]
    envs = [UavNavVectorEnv(24, engine=e) for e in ("numpy", "torch")]
    obs = [env.reset(seed=9)[0] for env in envs]
    start = [np.ones(24, dtype=bool), torch.ones(24, dtype=torch.bool)]
    rng = np.random.default_rng(1)
    for _ in range(400):
        (mu_a, sd_a), (mu_b, sd_b) = priors[0](obs[0], start[0]), priors[1](obs[1], start[1])
        assert isinstance(mu_b, torch.Tensor)
        np.testing.assert_allclose(mu_b.numpy(), mu_a, atol=1e-5)
        np.testing.assert_allclose(sd_b.numpy(), sd_a)
        act = mu_a + 0.3 * rng.standard_normal(mu_a.shape)
        out = [envs[0].step(act), envs[1].step(act)]
        obs = [out[0][0], out[1][0]]
        start = [out[0][2] | out[0][3], out[1][2] | out[1][3]]
    for key, value in priors[0].state_dict().items():
        np.testing.assert_allclose(priors[1].state_dict()[key], value, atol=1e-9)


def test_resolve_engine_accepts_what_is_here():
    assert resolve_engine("numpy") == Engine("numpy", "cpu")
    assert resolve_engine("torch", "cpu") == Engine("torch", "cpu")
    expected = Engine("torch", "cuda:0") if cuda_devices() else Engine("numpy", "cpu")
    assert resolve_engine("auto", "auto") == expected


def test_resolve_engine_refuses_bad_input_naming_what_is_available():
    with pytest.raises(
        ValueError, match=r"unknown engine 'jax'; valid engines: \['numpy', 'torch', 'auto'\]"
    ):
        resolve_engine("jax")
    with pytest.raises(ValueError, match="engine=numpy runs on the CPU only"):
        resolve_engine("numpy", "cuda")
    count = len(cuda_devices())
    with pytest.raises(ValueError, match=rf"device 'cuda:{count}' is not available for engine=torch"):
        resolve_engine("torch", f"cuda:{count}")
    with pytest.raises(ValueError, match=r"device 'tpu' is not available .* available: \['cpu'"):
        resolve_engine("torch", "tpu")
    with pytest.raises(ValueError, match="unknown engine"):
        UavNavVectorEnv(2, engine="cupy")


@pytest.mark.skipif(NO_GPU, reason="no CUDA device here")
def test_resolve_engine_cuda_when_present():
    assert resolve_engine("torch", "cuda") == Engine("torch", "cuda:0")


@pytest.mark.skipif(not NO_GPU, reason="a GPU is present here")
def test_cuda_refused_without_a_gpu():
    refused = r"device 'cuda:0' is not available for engine=torch \(no GPU is present\)"
    with pytest.raises(ValueError, match=refused + r"; available: \['cpu'\]"):
        resolve_engine("torch", "cuda")
    with pytest.raises(ValueError, match="no GPU is present"):
        gym.make("lwh/UavNav-v0", engine="torch", device="cuda:3")


@pytest.mark.skipif(NO_GPU, reason="no CUDA device here")
def test_cuda_simulator_equals_numpy():
    envs = [UavNavVectorEnv(64, engine="numpy"), UavNavVectorEnv(64, engine="torch", device="cuda")]
    obs = [env.reset(seed=4)[0] for env in envs]
    rng = np.random.default_rng(0)
    for _ in range(300):
        act = _actions(rng, 64)
        a, b = envs[0].step(act), envs[1].step(act)
        np.testing.assert_allclose(b[0].cpu().numpy(), a[0], atol=1e-5)
        np.testing.assert_array_equal(b[2].cpu().numpy(), a[2])
    assert obs[1].device.type == "cuda"
