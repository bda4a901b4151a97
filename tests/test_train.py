"""Config composition, validation, and tiny end-to-end runs of ``train``."""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from budget import tiny
from mlflow.tracking import MlflowClient
from train_helpers import CONF, TINY, make_cfg

from lwh.checkpoint import read_checkpoint
from lwh.config import ConfigError, validate
from lwh.train import train


@pytest.mark.parametrize(
    ("algo", "prior", "reward", "env", "tracking"),
    [
        (a, p, r, e, t)
        for a, p, r, e, t in itertools.product(
            ["lwh", "a3c"],
            ["senavo", "naive", None],
            ["sparse", "dense", "dense_printed", "gymuav_sparse"],
            ["paper", "paper_text", "gymuav_v1"],
            ["mlflow", "none"],
        )
        if (a == "a3c") == (p is None)
    ],
)
def test_every_config_group_composes_and_validates(algo, prior, reward, env, tracking):
    overrides = [f"algo={algo}", f"reward={reward}", f"env={env}", f"tracking={tracking}"]
    if prior:
        overrides.append(f"prior={prior}")
    s = validate(make_cfg(*overrides))
    assert s.algo_name == algo and s.reward == reward and s.env_preset == env
    assert s.prior == (prior or "none") and s.algo.use_prior == (algo == "lwh")


def test_defaults_are_table_ii():
    s = validate(make_cfg())
    L = s.algo
    assert (L.lr, L.t_max, L.gamma, L.gae_lambda, s.beta, s.sigma_h) == (1e-4, 20, 0.99, 1.0, 5e-5, 0.4)
    assert (s.total_steps, s.num_envs, s.eval_episodes) == (14_000_000, 16, 100)
    assert L.amsgrad and L.entropy_coef == 0.01 and L.decay_clock == "worker"
    # A3C's optimizer-step count: one sequential step per worker segment.
    assert (L.update, L.minibatches, L.runner) == ("sequential", None, "sync")


def test_algorithm_defaults_have_one_source():
    from lwh.algos.lwh import LwHConfig

    composed = validate(make_cfg()).algo
    assert composed == LwHConfig()
    a3c = validate(make_cfg("algo=a3c")).algo
    assert a3c == LwHConfig(name="a3c", use_prior=False)
    # The yaml files restate no value: every key of the option comes from the schema.
    for name in ("lwh", "a3c"):
        text = (Path(CONF) / "algo" / f"{name}.yaml").read_text()
        keys = [ln.split(":")[0] for ln in text.splitlines() if ln and not ln.startswith(("#", " ", "-"))]
        assert keys == ["defaults"], (name, keys)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["sigma_h=-0.1"], r"sigma_h=-0.1 must be > 0"),
        (["beta=-1e-5"], r"beta=-1e-05 must be >= 0"),
        (["algo=a3c", "prior=naive"], "learns without a prior"),
        (["algo.minibatches=0"], "algo.minibatches=0 must be >= 1"),
        (["algo.decay_clock=wall"], r"decay_clock='wall'"),
        (["+env.overrides.radius=3"], r"unknown simulator parameter\(s\) \['radius'\]"),
        (["algo.runner=threads"], r"algo.runner='threads' is not allowed; choose one of \['async', 'sync'\]"),
        (
            ["algo.update=batched"],
            r"algo.update='batched' is not allowed; choose one of \['a3c', 'sequential'\]",
        ),
        (
            ["algo.update=a3c", "algo.minibatches=5"],
            r"num_envs \(16\) to be a multiple of algo.minibatches \(5\)",
        ),
        (["seed=-1"], r"seed=-1 must be >= 0"),
        (["eval.seed=-3"], r"eval.seed=-3 must be >= 0"),
        (["algo.minibatches=17"], r"algo.minibatches=17 must be <= train.num_envs \(16\)"),
        (["algo.runner=async", "algo.minibatches=4"], r"algo.minibatches=4 applies to the sync runner"),
        (["algo.value_coef=-1"], r"algo.value_coef=-1.0 must be >= 0.0"),
    ],
)
def test_bad_values_name_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        validate(make_cfg(*overrides))


def test_tiny_run_without_tracking(tmp_path):
    result = train(make_cfg(*TINY, "tracking=none"), run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert set(result) == {
        "eval/success_rate", "eval/crash_rate", "eval/return", "eval/episode_length", "eval/best_success_rate"
    }  # fmt: skip
    run = tmp_path / "run"
    for name in (
        "config.yaml",
        "result.json",
        "checkpoints/last.pt",
        "final_trajectories.npz",
        "trajectory_0.png",
    ):
        assert (run / name).is_file(), name
    assert not (tmp_path / "mlflow.db").exists()


def test_same_seed_same_metrics(tmp_path):
    a = train(make_cfg(*TINY, "tracking=none", "seed=3"), run_dir=tmp_path / "a", launch_dir=tmp_path)
    b = train(make_cfg(*TINY, "tracking=none", "seed=3"), run_dir=tmp_path / "b", launch_dir=tmp_path)
    assert a == b
    sa = read_checkpoint(tmp_path / "a/checkpoints/last.pt")["runner"]["net"]["flat"]
    sb = read_checkpoint(tmp_path / "b/checkpoints/last.pt")["runner"]["net"]["flat"]
    np.testing.assert_array_equal(sa, sb)
    train(make_cfg(*TINY, "tracking=none", "seed=4"), run_dir=tmp_path / "c", launch_dir=tmp_path)
    sc = read_checkpoint(tmp_path / "c/checkpoints/last.pt")["runner"]["net"]["flat"]
    assert not np.array_equal(sa, sc)


def _client(tmp_path):
    return MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")


def test_mlflow_run_content(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    started = time.time()
    train(
        make_cfg(*TINY, "prior=naive", "sigma_h=0.3"),
        run_dir=tmp_path / "run",
        launch_dir=tmp_path,
        overrides=["prior=naive", "sigma_h=0.3"],
    )
    client = _client(tmp_path)
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == "FINISHED"
    p = run.data.params
    assert (p["algo"], p["prior"], p["sigma_h"], p["beta"], p["seed"], p["reward"], p["env"]) == (
        "lwh",
        "naive",
        "0.3",
        "5e-05",
        "0",
        "sparse",
        "paper",
    )
    assert p["algo.lr"] == "0.0001" and p["train.total_steps"] == "3200"
    tags = run.data.tags
    assert tags["hydra.overrides"] == "prior=naive sigma_h=0.3"
    assert len(tags["git.commit"]) in (7, 40) or tags["git.commit"] == "unknown"
    assert tags["git.dirty"] in ("true", "false", "unknown")
    import torch

    from lwh.machine import machine_tags

    # The machine it trained on, down to torch's CPU kernel level.
    assert tags["host.machine"] == machine_tags()["host.machine"]
    assert tags["host.machine"].endswith(
        f"torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}"
    )
    assert "host.resumed_on" not in tags
    # The last heartbeat: the whole run, taken on at step 0 (`experiments status` spans it).
    progress = json.loads(tags["lwh.progress"])
    assert (progress["steps"], progress["total"], progress["start_steps"]) == (3200, 3200, 0)
    # Whole seconds, taken during the run: never later than now (a rounded-up beat was).
    assert progress["fps"] > 0 and int(started) <= progress["time"] <= time.time()
    expected = {
        "eval/success_rate",
        "eval/crash_rate",
        "eval/return",
        "eval/episode_length",
        "train/episode_return",
        "train/success_rate",
        "train/prior_std",
        "train/fps",
        "loss/policy",
        "loss/value",
        "loss/entropy",
    }
    assert expected <= set(run.data.metrics)
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "eval/success_rate")]
    assert steps == [0, 1600, 3200]
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "checkpoints", "evaluation"} <= arts
    evals = {a.path for a in client.list_artifacts(run.info.run_id, "evaluation")}
    assert "evaluation/final_trajectories.npz" in evals and "evaluation/trajectory_0.png" in evals


@pytest.mark.parametrize(
    ("error", "status"), [(RuntimeError("boom"), "FAILED"), (KeyboardInterrupt(), "KILLED")]
)
def test_failed_or_interrupted_runs_are_not_left_running(tmp_path, monkeypatch, error, status):
    from lwh.algos.lwh import LwHRunner

    calls = {"n": 0}
    original = LwHRunner.iterate

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise error
        return original(self)

    monkeypatch.setattr(LwHRunner, "iterate", flaky)
    with pytest.raises(type(error)):
        train(make_cfg(*TINY), run_dir=tmp_path / "run", launch_dir=tmp_path)
    client = _client(tmp_path)
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == status


def test_finished_run_is_not_resumed_twice(tmp_path):
    cfg = make_cfg(*TINY, "tracking=none")
    train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    with pytest.raises(ConfigError, match="already finished"):
        train(make_cfg(*TINY, "tracking=none", f"train.resume_from={tmp_path / 'run'}"), launch_dir=tmp_path)
    with pytest.raises(ConfigError, match="config differs"):
        train(
            make_cfg(*TINY, "tracking=none", "seed=9", f"train.resume_from={tmp_path / 'run'}"),
            launch_dir=tmp_path,
        )


@pytest.mark.parametrize("learner", ["handwritten", "autograd"])
def test_async_runner_trains_and_checkpoints(tmp_path, learner):
    cfg = make_cfg(
        "algo.runner=async", f"algo.learner={learner}",
        *tiny(num_envs=2, steps=600, log_every=200, checkpoint_every=400, eval_every=400, trajectories=0,
              max_steps=50), "tracking=none",
    )  # fmt: skip
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert 0.0 <= result["eval/success_rate"] <= 1.0
    state = read_checkpoint(tmp_path / "run/checkpoints/last.pt")["runner"]
    assert state["global_steps"] >= 600
    assert float(state["optimizer"]["step"]) > 0  # the shared Adam stepped
    # ... on the shared weights: they moved away from the initial ones.
    from lwh.algos.registry import seed_stream

    if learner == "handwritten":
        from lwh.algos.actor_critic import ActorCritic

        initial = ActorCritic(22, rng=seed_stream(0, 0x1417)).params[0]
        assert np.abs(state["net"]["flat"] - initial).max() > 1e-6
    else:  # the autograd learner's module, its parameters by name
        from lwh.algos.network import ActorCriticNet, ParamLayout, initial_rows

        module = ActorCriticNet(22)
        layout = ParamLayout(module)
        rows = initial_rows(module, layout, [seed_stream(0, 0x1417)])
        initial = layout.unflatten(torch.from_numpy(rows[0]))
        assert sorted(state["net"]["params"]) == sorted(layout.names)
        moved = max(np.abs(state["net"]["params"][n] - initial[n].numpy()).max() for n in layout.names)
        assert moved > 1e-6
    # A checkpoint resumes only with the learner that wrote it, and says so.
    other = "handwritten" if learner == "autograd" else "autograd"
    resume = make_cfg(
        "algo.runner=async", f"algo.learner={other}", "tracking=none",
        *tiny(num_envs=2, steps=1200, trajectories=0, max_steps=50), f"train.resume_from={tmp_path / 'run'}",
    )  # fmt: skip
    with pytest.raises(ValueError, match="learner"):
        train(resume, launch_dir=tmp_path)


def test_resume_with_naive_prior_continues_exactly(tmp_path):
    # Naive-Pri carries per-env leg state: the runner's state_dict must include it.
    args = [*TINY, "tracking=none", "prior=naive"]
    train(make_cfg(*args, "train.total_steps=4800"), run_dir=tmp_path / "whole", launch_dir=tmp_path)
    train(make_cfg(*args, "train.total_steps=2560"), run_dir=tmp_path / "part", launch_dir=tmp_path)
    train(
        make_cfg(*args, "train.total_steps=4800", f"train.resume_from={tmp_path / 'part'}"),
        launch_dir=tmp_path,
    )
    whole = read_checkpoint(tmp_path / "whole/checkpoints/last.pt")["runner"]
    part = read_checkpoint(tmp_path / "part/checkpoints/last.pt")["runner"]
    np.testing.assert_array_equal(whole["net"]["flat"], part["net"]["flat"])
    for key in ("east_leg", "tol_ns_m", "tol_ew_m"):
        np.testing.assert_array_equal(whole["collector"]["prior"][key], part["collector"]["prior"][key])


@pytest.mark.parametrize(
    "name", sorted(p.stem for p in (Path(CONF).parent / "experiments" / "experiment").glob("*.yaml"))
)
def test_every_experiment_preset_composes_and_runs_tiny(tmp_path, name):
    cfg = make_cfg(f"+experiment={name}", *TINY, "train.total_steps=640", "eval.every=640", "tracking=none")
    s = validate(cfg)
    assert s.experiment == name
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert "eval/success_rate" in result


def test_resume_from_a_missing_checkpoint_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"train\.resume_from: no checkpoint at"):
        train(make_cfg(*TINY, "tracking=none", f"train.resume_from={tmp_path / 'nope'}"), launch_dir=tmp_path)


def test_progress_rate_is_the_rate_since_the_run_was_taken_on(tmp_path, monkeypatch):
    # `experiments status` turns lwh.progress into an ETA: a slow evaluation must lower the
    # rate from then on, not only in the window it fell in.
    import lwh.train.hooks as train_module

    beats = []
    evaluate = train_module.evaluate_run_policies

    def slow_evaluation(*args, **kwargs):
        time.sleep(0.3)
        return evaluate(*args, **kwargs)

    def spy(m, steps, fps, force=False):
        beats.append((time.perf_counter(), steps, fps, force))

    monkeypatch.setattr(train_module, "evaluate_run_policies", slow_evaluation)
    monkeypatch.setattr(train_module, "heartbeat", spy)
    train(make_cfg(*TINY, "tracking=none"), run_dir=tmp_path / "run", launch_dir=tmp_path)
    periodic = [(t, steps, fps) for t, steps, fps, force in beats if not force]
    assert (
        len(periodic) >= 4 and periodic[0][1] < 1600 < periodic[-2][1]
    )  # beats before and after an evaluation
    # steps / fps is the time since the start for every beat: they all point at one start
    starts = [t - steps / fps for t, steps, fps in periodic]
    assert max(starts) - min(starts) < 0.05
    assert beats[-1][3] and beats[-1][1] == 3200
