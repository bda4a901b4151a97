"""The run-level config is stated once: the schema (lwh/schema.py) holds every default and
bound, the yaml files restate none, Settings reads the schema's objects, and the algorithms'
schemas are stored by ``register_configs`` alone."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from lwh.algos import ALGOS, RunContext, register_algo, solo
from lwh.algos.lwh import LwHConfig
from lwh.config import ConfigError, Settings, bounds, register_configs, validate
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.schema import ConfigSchema, EvalSchema

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

register_configs()


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def public(s: Settings) -> dict[str, Any]:
    """Every name library code reads from Settings, with its value."""
    return {name: getattr(s, name) for name in DEFAULT_SETTINGS}


#: Settings of the default config, as the field-by-field copy of validate made them.
DEFAULT_SETTINGS: dict[str, Any] = {
    "algo_name": "lwh",
    "algo": LwHConfig(),
    "prior": "senavo",
    "sigma_h": 0.4,
    "sigma_is_variance": False,
    "beta": 5e-5,
    "naive_legs": NaiveLegs(),
    "reward": "sparse",
    "env_preset": "paper",
    "env_overrides": {},
    "env_id": None,
    "seed": 0,
    "total_steps": 14_000_000,
    "num_envs": 16,
    "log_every": 20_000,
    "checkpoint_every": 1_000_000,
    "torch_threads": 1,
    "resume_from": None,
    "eval_every": 500_000,
    "eval_episodes": 100,
    "eval_seed": 20_240_601,
    "eval_trajectories": 8,
    "tracking_backend": "mlflow",
    "tracking_uri": None,
    "experiment": "lwh",
    "flush_every_s": 30.0,
    "sweep_name": "",
    "sweep_variant": "",
    "sweep_cell": "",
    "sweep_args": "",
    "sweep_reuse": True,
}


def assert_same(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert got == want
    # The types too: 30.0 is not 30, nor 1 True.
    assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in want.items()}


def test_settings_of_the_default_config():
    s = validate(make_cfg())
    assert_same(public(s), DEFAULT_SETTINGS)
    assert s.context == RunContext(
        make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, 0, "paper", (), None
    )
    assert s.params == make_params("paper") and s.task is None


def test_settings_of_a_preset_cell():
    cfg = make_cfg(
        "+experiment=fig8", "algo=lwh", "prior=naive", "sigma_h=0.2", "seed=1", "prior.first_leg=east_west"
    )
    s = validate(cfg)
    want = DEFAULT_SETTINGS | {
        "prior": "naive",
        "sigma_h": 0.2,
        "seed": 1,
        "reward": "dense",
        "experiment": "fig8",
        "naive_legs": NaiveLegs(first_leg="east_west"),
    }
    assert_same(public(s), want)
    smoke = validate(make_cfg("+experiment=smoke", "algo=a3c", "seed=0"))
    want = DEFAULT_SETTINGS | {
        "algo_name": "a3c",
        "algo": LwHConfig(name="a3c", use_prior=False),
        "prior": "none",
        "total_steps": 4000,
        "num_envs": 4,
        "log_every": 1000,
        "checkpoint_every": 2000,
        "eval_every": 2000,
        "eval_episodes": 5,
        "eval_trajectories": 2,
        "experiment": "smoke",
    }
    assert_same(public(smoke), want)


def test_a_config_read_back_from_its_file_gives_the_same_settings():
    # lwh.evaluation validates a run's saved config.yaml: untyped, typed by the schema here.
    cfg = make_cfg("env=gymuav_v1", "+env.overrides.scope_m=150", "tracking=none", "beta=0")
    s = validate(cfg)
    again = validate(OmegaConf.create(OmegaConf.to_yaml(cfg)))
    assert again == s
    assert_same(public(again), public(s))
    assert s.env_overrides == {"scope_m": 150} and s.beta == 0.0 and s.tracking_backend == "none"


def test_a_file_with_a_wrongly_typed_value_is_refused():
    cfg = OmegaConf.create(OmegaConf.to_yaml(make_cfg()))
    cfg.train.num_envs = "many"
    with pytest.raises(ConfigError, match="num_envs"):
        validate(cfg)


BOUNDED = list(bounds(ConfigSchema()))


def test_the_bounded_keys():
    # Each bound of today; a new bounded field joins the parametrized test below by itself.
    assert {key for key, _, _ in BOUNDED} >= {
        "seed", "sigma_h", "beta", "train.total_steps", "train.num_envs", "train.log_every",
        "train.checkpoint_every", "train.torch_threads", "eval.every", "eval.episodes",
        "eval.trajectories", "eval.seed", "tracking.flush_every_s",
    }  # fmt: skip


def _outside(low: float, op: str) -> float:
    """The nearest value that breaks the bound (of low's type)."""
    return low if op == ">" else type(low)(low - 1)


@pytest.mark.parametrize(("key", "op", "low"), BOUNDED, ids=[k for k, _, _ in BOUNDED])
def test_every_bound_fires_naming_its_key(key, op, low):
    bad = _outside(low, op)
    with pytest.raises(ConfigError, match=f"^{re.escape(f'{key}={bad!r} must be {op} {low}')}$"):
        validate(make_cfg(f"{key}={bad!r}"))
    if op == ">=":  # the bound itself is allowed
        assert _get_setting(validate(make_cfg(f"{key}={low!r}")), key) == low


def _get_setting(s: Settings, key: str) -> Any:
    node: Any = s.config
    for part in key.split("."):
        node = getattr(node, part)
    return node


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["seed=-1"], "seed=-1 must be >= 0"),
        (["sigma_h=0"], "sigma_h=0.0 must be > 0.0"),
        (["sigma_h=-0.1"], "sigma_h=-0.1 must be > 0.0"),
        (["algo=a3c", "sigma_h=-0.5"], "sigma_h=-0.5 must be >= 0.0"),  # no prior: 0 is allowed
        (["beta=-1e-5"], "beta=-1e-05 must be >= 0.0"),
        (["train.num_envs=0"], "train.num_envs=0 must be >= 1"),
        (["eval.trajectories=-2"], "eval.trajectories=-2 must be >= 0"),
        (["eval.seed=-3"], "eval.seed=-3 must be >= 0"),
        (["tracking.flush_every_s=-1"], "tracking.flush_every_s=-1.0 must be >= 0.0"),
        # The first bad key in the schema's order is the one named.
        (["train.total_steps=0", "beta=-1"], "train.total_steps=0 must be >= 1"),
    ],
)
def test_bound_messages(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(make_cfg(*overrides))
    assert str(err.value) == message


def test_sigma_h_zero_is_allowed_without_a_prior():
    assert validate(make_cfg("algo=a3c", "sigma_h=0")).sigma_h == 0.0


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("prior.name=expert", "prior='expert' is not allowed; choose one of ['naive', 'none', 'senavo']"),
        ("reward.name=shaped", "reward='shaped' is not allowed; choose one of"),
        ("env.preset=moon", "env='moon' is not allowed; choose one of"),
        ("tracking.backend=wandb", "tracking='wandb' is not allowed; choose one of ['mlflow', 'none']"),
        ("algo.name=toy", "algo.name='toy' is not allowed; choose one of"),
    ],
)
def test_choices_name_the_allowed_values(override, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        validate(make_cfg(override))


def test_the_evaluation_seed_has_one_home():
    from lwh.evaluation import EVAL_SEED

    assert EvalSchema.seed == EVAL_SEED == 20_240_601
    assert make_cfg().eval.seed == EVAL_SEED
    for path in [*(ROOT / "lwh").rglob("*.py"), *(ROOT / "analysis").rglob("*.py"), *CONF.rglob("*.yaml")]:
        if path.name != "schema.py":
            assert not re.search(r"20_?240_?601", path.read_text()), path


# -- the yaml files restate no schema default --------------------------------------------------------------


def _restated(node: dict[str, Any], schema: Any, where: str) -> list[str]:
    """The keys of a yaml mapping whose value equals the schema's default (or that the
    schema lacks)."""
    out = []
    for key, value in node.items():
        if key in ("defaults", "hydra"):
            continue
        if not hasattr(schema, key):
            out.append(f"{where}{key} (not in the schema)")
            continue
        default = getattr(schema, key)
        if dataclasses.is_dataclass(default) and isinstance(value, dict):
            out += _restated(value, default, f"{where}{key}.")
        elif value == default:
            out.append(f"{where}{key}: {value!r}")
    return out


def _load(path: Path) -> dict[str, Any]:
    tree = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    assert isinstance(tree, dict), path
    return tree


#: The groups with a run-level schema: their options' keys sit under the group's name.
SCHEMA_GROUPS = [
    f.name for f in dataclasses.fields(ConfigSchema) if dataclasses.is_dataclass(f.default_factory)
]


def test_yaml_files_restate_no_schema_default():
    assert {"prior", "reward", "env", "tracking"} <= set(SCHEMA_GROUPS)
    defaults = ConfigSchema()
    restated: list[str] = []
    for group in SCHEMA_GROUPS:
        for path in sorted((CONF / group).glob("*.yaml")):
            restated += _restated(_load(path), getattr(defaults, group), f"{path.relative_to(ROOT)}: ")
    # The run-level file and the paper presets (both at the package root).
    for path in [CONF / "config.yaml", *sorted((ROOT / "experiments" / "experiment").glob("*.yaml"))]:
        restated += _restated(_load(path), defaults, f"{path.relative_to(ROOT)}: ")
    assert not restated, "\n".join(restated)


def test_the_checker_sees_a_restated_default():
    assert _restated({"name": "naive", "sigma_is_variance": False}, ConfigSchema().prior, "") == [
        "sigma_is_variance: False"
    ]
    assert _restated({"train": {"num_envs": 16, "log_every": 5}}, ConfigSchema(), "") == [
        "train.num_envs: 16"
    ]


def test_config_yaml_holds_only_its_defaults_list_and_hydra():
    assert set(_load(CONF / "config.yaml")) == {"defaults", "hydra"}


@pytest.mark.parametrize("path", sorted((CONF / "algo").glob("*.yaml")), ids=lambda p: p.stem)
def test_algo_options_carry_only_their_defaults_list(path):
    tree = _load(path)
    assert set(tree) == {"defaults"}
    assert tree["defaults"][0] == f"{path.stem}_schema"


# -- the algorithms' schemas come from register_configs -----------------------------------------------------


@dataclasses.dataclass
class ProbeConfig:
    name: str = "probe"
    rate: float = 0.25


def test_register_configs_stores_every_registered_algorithm():
    store = ConfigStore.instance()
    register_algo("probe", ProbeConfig(), solo(lambda config, ctx: None))  # type: ignore[arg-type, return-value]
    try:
        assert "probe_schema.yaml" not in store.repo["algo"]  # registering touches no Hydra store
        register_configs()
        node = store.load("algo/probe_schema.yaml").node
        assert OmegaConf.to_container(node) == {"name": "probe", "rate": 0.25}
        assert OmegaConf.get_type(node) is ProbeConfig
        for name in ALGOS:
            assert f"{name}_schema.yaml" in store.repo["algo"], name
        assert "base_config.yaml" in store.repo
    finally:
        ALGOS.pop("probe")
        store.repo["algo"].pop("probe_schema.yaml", None)
