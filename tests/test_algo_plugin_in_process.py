"""The algorithm seam in process: the toy algorithm of ``tests/plugins`` registered from
outside the package, composed through its own config search path, trains through ``train``
into MLflow, and its schema validates. The same through ``run.py`` is in
test_algo_interface.py (``e2e``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from budget import tiny
from hydra.core.config_store import ConfigStore
from mlflow.tracking import MlflowClient
from train_helpers import make_cfg

from lwh.algos import ALGOS
from lwh.config import ConfigError, register_configs, validate
from lwh.train import train

PLUGINS = Path(__file__).resolve().parent / "plugins"
SEARCH = f"hydra.searchpath=[file://{PLUGINS / 'conf'}]"


@pytest.fixture(scope="module", autouse=True)
def toy_registered():
    """``import toy_algo``, as a user's own package registers its algorithm, then
    ``register_configs()``, as run.py calls it after the imports (it stores every registered
    algorithm's schema)."""
    sys.path.insert(0, str(PLUGINS))
    try:
        import toy_algo  # noqa: F401 - registers algo=toy
    finally:
        sys.path.remove(str(PLUGINS))
    register_configs()
    yield
    # Unregistered again: later tests in this process ship configs (and Hydra's config store)
    # to worker processes, where toy_algo is not importable.
    ALGOS.pop("toy", None)
    ConfigStore.instance().repo.get("algo", {}).pop("toy_schema.yaml", None)
    sys.modules.pop("toy_algo", None)


def test_the_toy_algorithm_trains_through_train_into_mlflow(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg = make_cfg("algo=toy", SEARCH, *tiny(eval_every=640), "algo.throttle=0.8")
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert 0.0 <= result["eval/success_rate"] <= 1.0
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.params["algo"] == "toy" and run.data.params["algo.throttle"] == "0.8"
    assert run.data.params["algo.steps_per_iter"] == "10"  # the schema's default
    assert "loss/toy" in run.data.metrics and "eval/success_rate" in run.data.metrics
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "eval/success_rate")]
    assert steps == [0, 640, 1280]


@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("algo.throttle=fast", "Error merging override algo.throttle=fast"),  # the schema's type
        ("+algo.lr=0.1", "unexpected keyword argument 'lr'"),  # a key the schema lacks
    ],
)
def test_the_toy_schema_refuses_bad_values(arg, needle):
    with pytest.raises(Exception, match=needle) as err:  # Hydra's composition or validate's
        validate(make_cfg("algo=toy", SEARCH, arg))
    assert not isinstance(err.value, AssertionError)


def test_the_toy_algorithms_own_check_names_the_value():
    with pytest.raises(ConfigError, match=r"algo.throttle=2.0 must lie in \[-1, 1\]"):
        validate(make_cfg("algo=toy", SEARCH, "algo.throttle=2"))
