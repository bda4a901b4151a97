"""Standard gymnasium tasks (env=gym): the action mapping, autoreset conventions, the
MountainCar prior, config checks, demonstrations, and every algorithm end to end."""

from __future__ import annotations

import numpy as np
import pytest
from budget import budget
from mlflow.tracking import MlflowClient
from train_helpers import make_cfg

from lwh.config import ConfigError, validate
from lwh.envs.gym_task import GymTask
from lwh.priors import make_gym_prior
from lwh.runs.demos import DemoSpec, generate
from lwh.train import train

MC = "MountainCarContinuous-v0"


def test_tasks_are_checked_and_sized():
    task = GymTask(MC)
    assert (task.obs_dim, task.act_dim) == (2, 1)
    assert (GymTask("Pendulum-v1").obs_dim, GymTask("Pendulum-v1").act_dim) == (3, 1)
    with pytest.raises(ValueError, match="'Nope-v0' is not a registered gymnasium env"):
        GymTask("Nope-v0")
    with pytest.raises(ValueError, match="a continuous 1-D Box is needed"):
        GymTask("CartPole-v1")


def test_actions_in_minus_one_one_map_onto_the_task_box():
    env = GymTask("Pendulum-v1").make_vector(3)
    env.reset(seed=0)
    env.step(np.array([[1.0], [-0.5], [7.0]]))  # the last is clipped to 1
    torques = [e.unwrapped.last_u for e in env.env.envs]
    np.testing.assert_allclose(np.ravel(torques), [2.0, -1.0, 2.0], rtol=1e-6)


def test_the_momentum_prior_reaches_the_flag_and_the_episode_end_is_reported():
    env = GymTask(MC).make_vector(2)
    prior = make_gym_prior("momentum", MC, 0.4)
    obs, _ = env.reset(seed=5)
    start = np.ones(2, dtype=bool)
    for _ in range(999):
        mean, std = prior(obs, start)
        assert mean.shape == std.shape == (2, 1) and np.all(np.abs(mean) == 1.0) and np.all(std == 0.4)
        obs, reward, terminated, truncated, info = env.step(mean)
        start = terminated | truncated
        if terminated.any():
            break
    assert terminated.any() and info["success"].tolist() == terminated.tolist()
    i = int(np.flatnonzero(terminated)[0])
    assert info["final_obs"][i, 0] >= 0.45  # the flag, before the autoreset
    assert obs[i, 0] < -0.3  # the next episode's start
    with pytest.raises(ValueError, match=r"written for MountainCarContinuous-v0, not env\.id=Pendulum-v1"):
        make_gym_prior("momentum", "Pendulum-v1", 0.4)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env=gym", "prior=senavo"], r"prior='senavo' is not allowed; choose one of \['momentum', 'none'\]"),
        (
            ["env=gym", "env.id=Pendulum-v1", "algo=lwh", "prior=momentum"],
            "written for MountainCarContinuous",
        ),
        (["env=gym", "env.id=CartPole-v1", "algo=a3c"], "continuous 1-D Box"),
        (["prior=momentum"], r"prior='momentum' is not allowed; choose one of \['naive', 'none', 'senavo'\]"),
        (["env=gym", "algo=ddpgfd", "prior=none"], "algo=ddpgfd learns from demonstrations and prior=none"),
        (["+env.id=Pendulum-v1"], "applies to env=gym, not env=paper"),
    ],
)
def test_bad_task_settings_are_refused_early(overrides, message):
    with pytest.raises(ConfigError, match=message):
        validate(make_cfg(*overrides))


def test_demonstrations_on_a_gym_task(tmp_path):
    spec = DemoSpec(
        "momentum", 0.4, env_preset="gym", env_overrides=(("id", MC),), transitions=600, num_envs=4
    )
    demos = generate(spec)
    assert demos.arrays["obs"].shape == (600, 2) and demos.arrays["action"].shape == (600, 1)
    assert spec.as_dict()["obs_dim"] == 2
    assert np.all(np.abs(demos.arrays["action"]) <= 1.0)


ALGOS_ON_GYM = [
    ["algo=ddpgfd", "prior=momentum"],
    ["algo=pofd", "prior=momentum"],
    ["algo=lwh", "prior=momentum"],
    ["algo=ddpg"],
    ["algo=a3c"],
]


@pytest.mark.parametrize("algo", ALGOS_ON_GYM)
def test_every_algorithm_trains_on_a_gym_task_into_mlflow(tmp_path, monkeypatch, algo):
    monkeypatch.setenv("LWH_DEMO_CACHE", str(tmp_path / "demos"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = make_cfg(
        "env=gym", *algo, *budget(steps=1600, num_envs=4, eval_every=800, episodes=3, log_every=400,
                                  checkpoint_every=800), f"tracking.tracking_uri={uri}",
        "algo.demo_transitions=500" if "prior=momentum" in algo and "algo=lwh" not in algo else "seed=0",
        "algo.learning_starts=100" if "ddpg" in algo[0] else "seed=0",
    )  # fmt: skip
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert 0.0 <= result["eval/success_rate"] <= 1.0 and result["eval/episode_length"] <= 999
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == "FINISHED" and run.data.params["env.id"] == MC
    assert len(client.get_metric_history(run.info.run_id, "eval/return")) == 3
    if "prior=momentum" in algo and "algo=lwh" not in algo:
        (ds,) = run.inputs.dataset_inputs
        assert ds.dataset.name == "demos-momentum-gym-s0" and len(ds.dataset.digest) == 36


def test_a_resumed_ddpgfd_run_on_a_gym_task_cuts_its_n_step_returns_at_the_restart(tmp_path, monkeypatch):
    import dataclasses

    from lwh.algos import RunContext
    from lwh.algos.ddpgfd import DDPGfDRunner
    from lwh.algos.ddpgfd_config import DDPGfDConfig
    from lwh.priors import NaiveLegs

    monkeypatch.setenv("LWH_DEMO_CACHE", str(tmp_path / "demos"))
    task = GymTask(MC)
    ctx = RunContext(
        None, "sparse", "momentum", 0.4, False, NaiveLegs(), 0.0, 2, 0, "gym", (("id", MC),), task
    )
    cfg = DDPGfDConfig(demo_transitions=300, hidden=[8], batch_size=4, learning_starts=10, buffer_size=40)
    run = DDPGfDRunner(cfg, [ctx])
    for _ in range(7):
        run.iterate()
    newest = run.memory.demo_size + ((run.memory.row - 1) % run.memory.rows) * 2
    assert not run.memory.ended[0, newest : newest + 2].any()  # mid-episode
    again = DDPGfDRunner(cfg, [dataclasses.replace(ctx)])
    again.load_state_dict([run.state_dict(0)])
    assert again.memory.ended[0, newest : newest + 2].all()  # the episodes were cut there
    assert not again.memory.terminated[0, newest : newest + 2].any()  # as truncations: bootstrapped
    again.iterate()
