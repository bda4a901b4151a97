"""docs/extending.md's two worked examples: a new loss term registered as a plugin (LwH with a
KL penalty to the prior, no gradient code) and another trunk chosen by config. Each trains
through run.py into MLflow like the built-in algorithms, and the new term does what it says."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from budget import tiny
from mlflow.tracking import MlflowClient

from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = Path(__file__).resolve().parent / "plugins"
LAUNCH = (
    "import runpy, sys; sys.path.insert(0, {plugins!r}); import lwh_kl, lwh_broken; "
    "sys.argv = ['run.py'] + sys.argv[1:]; runpy.run_path({run!r}, run_name='__main__')"
)


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    code = LAUNCH.format(plugins=str(PLUGINS), run=str(ROOT / "run.py"))
    search = f"hydra.searchpath=[file://{PLUGINS / 'conf'}]"
    return subprocess.run(
        [sys.executable, "-c", code, search, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )


@pytest.fixture
def kl_plugin():
    """``import lwh_kl`` (it registers algo=lwh_kl), unregistered again afterwards: later tests
    in this process ship the registry and Hydra's config store to worker processes, where
    lwh_kl is not importable."""
    from hydra.core.config_store import ConfigStore

    from lwh.algos import ALGOS

    sys.path.insert(0, str(PLUGINS))
    try:
        import lwh_kl
    finally:
        sys.path.remove(str(PLUGINS))
    yield lwh_kl
    ALGOS.pop("lwh_kl", None)
    ConfigStore.instance().repo.get("algo", {}).pop("lwh_kl_schema.yaml", None)
    sys.modules.pop("lwh_kl", None)


def test_the_kl_penalty_pulls_the_policy_to_the_prior(kl_plugin):
    KLConfig, KLRunner = kl_plugin.KLConfig, kl_plugin.KLRunner
    ctx = RunContext(make_params("paper"), "sparse", "naive", 0.4, False, NaiveLegs(), 5e-5, 4, 0)
    kl = {}
    for coef in (0.0, 1.0):
        runner = KLRunner(
            KLConfig(compile=False, kl_coef=coef, lr=1e-3), [ctx, dataclasses.replace(ctx, seed=1)]
        )
        kl[coef] = np.array([[m["loss/kl_prior"] for m in runner.iterate()] for _ in range(30)])
    # From the same start, with the penalty each member's KL to the prior falls well below
    # its course without.
    assert (kl[1.0][-5:].mean(0) < 0.5 * kl[0.0][-5:].mean(0)).all(), (kl[0.0][-5:], kl[1.0][-5:])


@pytest.mark.e2e  # two run.py runs
def test_both_examples_train_through_run_py_into_mlflow(tmp_path):
    budget = tiny(steps=3200, eval_every=1600, episodes=4, max_steps=None)
    runs = {
        "kl": ["algo=lwh_kl", "prior=naive", "algo.kl_coef=0.5", "algo.compile=false"],
        "trunk": ["algo=lwh", "algo.learner=autograd", "algo.hidden=64-64", "algo.layer_norm=true",
                  "algo.compile=false"],
    }  # fmt: skip
    for name, args in runs.items():
        out = _run([*args, *budget, f"tracking.experiment={name}"], tmp_path)
        assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (kl,) = client.search_runs([client.get_experiment_by_name("kl").experiment_id])
    (trunk,) = client.search_runs([client.get_experiment_by_name("trunk").experiment_id])
    for run in (kl, trunk):
        assert run.info.status == "FINISHED"
        assert "eval/success_rate" in run.data.metrics and "loss/policy" in run.data.metrics
    assert kl.data.params["algo"] == "lwh_kl" and kl.data.params["algo.kl_coef"] == "0.5"
    assert "loss/kl_prior" in kl.data.metrics
    assert trunk.data.params["algo.hidden"] == "64-64" and trunk.data.params["algo.layer_norm"] == "True"
    assert trunk.data.tags["lwh.run_key"] != kl.data.tags["lwh.run_key"]


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["algo=lwh_kl", "prior=naive", "algo.kl_coef=-1"], "algo.kl_coef=-1.0 must be >= 0"),
        (
            ["algo=lwh_kl", "prior=naive", "algo.learner=handwritten"],
            "algo=lwh_kl needs algo.learner=autograd",
        ),
        (
            ["algo=lwh", "algo.learner=autograd", "algo.hidden=64-x"],
            "algo.hidden='64-x' must be widths >= 1",
        ),
        (
            ["algo=lwh", "algo.learner=autograd", "algo.activation=swish"],
            "algo.activation='swish' is not allowed",
        ),
        (
            ["algo=lwh_sumless", "prior=naive"],
            "algo=lwh_sumless: the loss's total must be a scalar (a 0-dim tensor), got (",
        ),
        (
            ["algo=lwh_narrow", "prior=naive"],
            "algo=lwh_narrow: the network's first layer takes 23 inputs, the observation has 22",
        ),
    ],
)
def test_bad_network_and_loss_settings_are_refused_before_anything_is_written(tmp_path, args, needle):
    out = _run(args, tmp_path)  # MLflow into tmp_path/mlflow.db, had a run started
    assert out.returncode != 0 and needle in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "mlflow.db").exists() and not list(tmp_path.rglob("*.pt"))
