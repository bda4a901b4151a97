"""A study's search space is checked before any trial starts; its values reach the trials'
jobs exactly; its objective and name are what the docs say."""

from __future__ import annotations

import optuna.distributions as od
import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from lwh.tune.objective import objective
from lwh.tune.space import SpaceError, as_override, search_space
from lwh.tune.study import default_storage, study_name

CONFIG = OmegaConf.create(
    {"algo": {"name": "pofd", "lambda_1": 1e-3, "disc_updates": 1, "noise": "gaussian", "use_prior": False},
     "seed": 0, "hydra": {"run": {"dir": "x"}}}
)  # fmt: skip


def test_nested_and_dotted_keys_name_the_same_space():
    nested = {"algo": {"lambda_1": {"type": "float", "low": 0.1, "high": 1.0}}}
    dotted = {"algo.lambda_1": {"type": "float", "low": 0.1, "high": 1.0}}
    assert (
        search_space(nested, CONFIG)
        == search_space(dotted, CONFIG)
        == search_space(OmegaConf.create(nested), CONFIG)
    )


def test_a_good_space_gives_optunas_distributions():
    space = search_space(
        {
            "algo.lambda_1": {"type": "float", "low": 1e-4, "high": 1.0, "log": True},
            "algo.disc_updates": {"type": "int", "low": 1, "high": 4},
            "algo.noise": {"type": "categorical", "choices": ["gaussian", "ou"]},
            "algo.use_prior": {"type": "categorical", "choices": [True, False]},
        },
        CONFIG,
    )
    assert space == {
        "algo.lambda_1": od.FloatDistribution(1e-4, 1.0, log=True),
        "algo.disc_updates": od.IntDistribution(1, 4),
        "algo.noise": od.CategoricalDistribution(["gaussian", "ou"]),
        "algo.use_prior": od.CategoricalDistribution([True, False]),
    }


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (
            {"algo.lamda_1": {"type": "float", "low": 0.1, "high": 1}},
            "algo.lamda_1: the config has no key algo.lamda_1",
        ),
        (
            {"algo.lambda_1": {"type": "float", "low": 1.0, "high": 0.1}},
            r"algo.lambda_1: the range \[1.0, 0.1\] is empty",
        ),
        ({"algo.lambda_1": {"type": "float", "low": 0.1, "high": 0.1}}, "is empty"),
        (
            {"algo.lambda_1": {"type": "loguniform", "low": 0.1, "high": 1}},
            "type 'loguniform' is not a distribution",
        ),
        (
            {"algo.lambda_1": {"type": "float", "lo": 0.1, "high": 1}},
            "float takes low, high, log, step, not lo",
        ),
        ({"algo.lambda_1": {"type": "float", "low": 0.0, "high": 1, "log": True}}, "log needs low > 0"),
        (
            {"algo.noise": {"type": "categorical", "choices": []}},
            "algo.noise: categorical needs a non-empty list",
        ),
        (
            {"algo.disc_updates": {"type": "float", "low": 0.5, "high": 2}},
            "a float distribution does not fit algo.disc_updates",
        ),
        ({"algo.noise": {"type": "int", "low": 0, "high": 2}}, "does not fit algo.noise"),
        ({"algo": {"type": "int", "low": 0, "high": 2}}, "algo is a group of settings"),
        ({"hydra.run.dir": {"type": "categorical", "choices": ["a"]}}, "only the run's own settings"),
        ({"algo.disc_updates": {"type": "int", "low": 0.5, "high": 2}}, "int needs a whole low"),
        ({"algo.lambda_1": 0.1}, "give a mapping with a type"),
        ({}, "hydra.sweeper.params is empty"),
    ],
)
def test_a_bad_space_is_refused_naming_the_key(params, message):
    with pytest.raises(SpaceError, match=message):
        search_space(params, CONFIG)


@pytest.mark.parametrize("value", [0.1 + 0.2, 1e-5, 3, True, "ou", "it's a\\b", None])
def test_a_value_reaches_the_job_exactly(value):
    override = OverridesParser.create().parse_override(as_override("algo.x", value))
    assert override.key_or_group == "algo.x" and override.value() == value


def test_the_objective_is_the_mean_of_the_last_k_by_step():
    assert objective([(30, 0.5), (10, 0.1), (20, 0.3)], 2) == pytest.approx(0.4)
    assert objective([(10, 0.1)], 3) == pytest.approx(0.1)
    assert objective([], 3) is None


def test_a_study_is_named_by_what_defines_it_and_stored_beside_the_mlflow_store(tmp_path):
    defines = {"space": {"a": 1}}
    name = study_name("tune_pofd", ["train.total_steps=20000", "hydra.sweeper.n_trials=4"], defines)
    assert name.startswith("tune_pofd-") and len(name) == len("tune_pofd-") + 12
    assert name == study_name("tune_pofd", ["train.total_steps=20000", "hydra.sweeper.n_trials=8"], defines)
    assert name != study_name("tune_pofd", ["train.total_steps=40000"], defines)
    assert name != study_name("tune_pofd", ["train.total_steps=20000"], {"space": {"a": 2}})
    assert (
        default_storage(f"sqlite:///{tmp_path}/m/mlflow.db", tmp_path) == f"sqlite:///{tmp_path}/m/optuna.db"
    )
    assert default_storage("http://127.0.0.1:5000", tmp_path) == f"sqlite:///{tmp_path}/optuna.db"
