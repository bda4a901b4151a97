"""Typed configuration: the schemas Hydra validates against, the checks on values, and
:class:`Settings`, the only form library code sees.

:func:`register_configs` stores the run-level schema (``lwh.schema.ConfigSchema``) in Hydra's
ConfigStore as ``base_config`` and each registered algorithm's config dataclass as
``algo/<name>_schema``; composition then rejects unknown keys and wrongly typed values (a
non-numeric step count, say). :func:`validate` checks the choices, the ranges the schema's
fields carry and the cross-field rules, and returns the schema objects as :class:`Settings`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import reduce
from typing import Any, Generic, TypeVar

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from lwh.algos import ALGOS, RunContext
from lwh.engine import Engine, resolve_engine
from lwh.envs.gym_task import GymTask
from lwh.envs.params import PRESETS, NavParams, make_params
from lwh.envs.rewards import REWARD_SCHEMES
from lwh.errors import ConfigError
from lwh.priors import GYM_PRIORS, PRIORS, NaiveLegs
from lwh.schema import ConfigSchema
from lwh.tracking.uri import CredentialsInUriError, refuse_credentials

#: ``env=gym``: a gymnasium task (``env.id``) instead of a simulator preset.
GYM = "gym"

T = TypeVar("T")


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore: ``base_config`` (the first entry of
    conf/config.yaml) and ``algo/<name>_schema`` for every algorithm in ``lwh.algos.ALGOS``
    (the first entry of ``conf/algo/<name>.yaml``). Call it after registering any plugin
    algorithm and before composing; calling it again stores the same nodes again."""
    store = ConfigStore.instance()
    store.store(name="base_config", node=ConfigSchema)
    for name, spec in ALGOS.items():
        store.store(group="algo", name=f"{name}_schema", node=spec.defaults)


def _get(node: Any, key: str) -> Any:
    """The value of a dotted key in nested dataclasses."""
    return reduce(getattr, key.split("."), node)


class _Key(Generic[T]):
    """A read-only attribute of :class:`Settings`: one dotted key of its config."""

    def __init__(self, key: str):
        self.key = key

    def __get__(self, settings: Settings | None, owner: type | None = None) -> T:
        if settings is None:
            return self  # type: ignore[return-value]  # the class attribute itself
        return _get(settings.config, self.key)


@dataclass(frozen=True)
class Settings:
    """A validated run configuration, in the types the library takes.

    ``config`` is the run-level schema's dataclasses with ``config.algo`` the algorithm's own
    config dataclass; the flat names below (``s.total_steps``, ``s.eval_seed``, ...) read its
    keys (the schema documents each).
    """

    config: ConfigSchema

    algo = _Key[Any]("algo")  # the algorithm's config dataclass
    algo_name = _Key[str]("algo.name")
    prior = _Key[str]("prior.name")
    sigma_h = _Key[float]("sigma_h")
    sigma_is_variance = _Key[bool]("prior.sigma_is_variance")
    beta = _Key[float]("beta")
    reward = _Key[str]("reward.name")
    env_preset = _Key[str]("env.preset")
    env_overrides = _Key[dict[str, Any]]("env.overrides")
    env_id = _Key[str | None]("env.id")
    engine_name = _Key[str]("engine.name")
    engine_device = _Key[str]("engine.device")
    seed = _Key[int]("seed")
    total_steps = _Key[int]("train.total_steps")
    num_envs = _Key[int]("train.num_envs")
    log_every = _Key[int]("train.log_every")
    checkpoint_every = _Key[int]("train.checkpoint_every")
    torch_threads = _Key[int]("train.torch_threads")
    resume_from = _Key[str | None]("train.resume_from")
    eval_every = _Key[int]("eval.every")
    eval_episodes = _Key[int]("eval.episodes")
    eval_seed = _Key[int]("eval.seed")
    eval_trajectories = _Key[int]("eval.trajectories")
    tracking_backend = _Key[str]("tracking.backend")
    tracking_uri = _Key[str | None]("tracking.tracking_uri")
    experiment = _Key[str]("tracking.experiment")
    flush_every_s = _Key[float]("tracking.flush_every_s")
    sweep_name = _Key[str]("sweep.name")
    sweep_variant = _Key[str]("sweep.variant")
    sweep_cell = _Key[str]("sweep.cell")
    sweep_args = _Key[str]("sweep.args")
    sweep_study = _Key[str]("sweep.study")
    sweep_trial = _Key[int]("sweep.trial")
    sweep_parent_run = _Key[str]("sweep.parent_run")
    sweep_storage = _Key[str]("sweep.storage")
    sweep_pruner = _Key[str]("sweep.pruner")
    sweep_reuse = _Key[bool]("sweep.reuse")
    pbt = _Key[Any]("pbt")  # PbtSchema

    @property
    def naive_legs(self) -> NaiveLegs:
        """Naive-Pri's switches (``prior.first_leg``, ``prior.reset_each_episode``,
        ``prior.map_size_m``)."""
        p = self.config.prior
        return NaiveLegs(
            first_leg=p.first_leg, reset_each_episode=p.reset_each_episode, map_size_m=p.map_size_m
        )

    @property
    def engine(self) -> Engine:
        """The engine and device (``engine.*``, ``auto`` resolved on this machine)."""
        return resolve_engine(self.engine_name, self.engine_device)

    @property
    def params(self) -> NavParams | None:
        """The simulator parameters (None on a gymnasium task)."""
        return None if self.env_preset == GYM else make_params(self.env_preset, **self.env_overrides)

    @property
    def task(self) -> GymTask | None:
        """The gymnasium task (``env=gym``), else None."""
        return GymTask(self.env_id) if self.env_preset == GYM and self.env_id else None

    @property
    def context(self) -> RunContext:
        """What the algorithm gets besides its own config."""
        return RunContext(
            params=self.params,
            reward=self.reward,
            prior=self.prior,
            sigma_h=self.sigma_h,
            sigma_is_variance=self.sigma_is_variance,
            naive_legs=self.naive_legs,
            beta=self.beta,
            num_envs=self.num_envs,
            seed=self.seed,
            env_preset=self.env_preset,
            env_overrides=(("id", self.env_id),)
            if self.env_preset == GYM
            else tuple(sorted(self.env_overrides.items())),
            task=self.task,
            engine=self.engine,
        )


def bounds(run: ConfigSchema) -> Iterator[tuple[str, str, float]]:
    """``(dotted key, ">=" or ">", low)`` of every bounded run-level field, in the schema's
    order, with each bound as it applies to ``run`` (``ge_when``, see ``lwh.schema``)."""

    def walk(cls: type, prefix: str) -> Iterator[tuple[str, str, float]]:
        for f in dataclasses.fields(cls):
            key = f"{prefix}{f.name}"
            kind = f.default_factory if f.default_factory is not dataclasses.MISSING else None
            if dataclasses.is_dataclass(kind):
                yield from walk(kind, f"{key}.")
            elif "ge" in f.metadata:
                yield key, ">=", f.metadata["ge"]
            elif "gt" in f.metadata:
                when = f.metadata.get("ge_when")
                relaxed = when is not None and _get(run, when[0]) == when[1]
                yield key, ">=" if relaxed else ">", f.metadata["gt"]

    return walk(ConfigSchema, "")


def check_bounds(run: ConfigSchema) -> None:
    """Raise :class:`ConfigError` for the first run-level value outside its field's bound
    (in the schema's order), naming its key, its value and the bound."""
    for key, op, low in bounds(run):
        value = _get(run, key)
        if value < low or (op == ">" and value == low):
            raise ConfigError(f"{key}={value!r} must be {op} {low}")


def _choice(key: str, value: Any, allowed: list[str]) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of {sorted(allowed)}")


def _typed(cfg: DictConfig) -> ConfigSchema:
    """The run-level sections of ``cfg`` as the schema's dataclasses, ``algo`` left None (its
    own dataclass is built apart). A config read back from a file (untyped) is typed here."""
    keys = [f.name for f in dataclasses.fields(ConfigSchema) if f.name != "algo" and f.name in cfg]
    try:
        node = OmegaConf.merge(
            OmegaConf.structured(ConfigSchema(algo=None)), OmegaConf.masked_copy(cfg, keys)
        )
        run = OmegaConf.to_object(node)
    except OmegaConfBaseException as err:
        raise ConfigError(str(err)) from None
    assert isinstance(run, ConfigSchema)
    return run


#: The settings PBT can copy and perturb, with the lowest value each keeps (``lr`` is
#: Adam's, ``entropy_coef`` the entropy bonus's, each member's own in the engine).
PBT_SETTINGS = {"sigma_h": 1e-6, "beta": 0.0, "lr": 1e-8, "entropy_coef": 0.0}


def pbt_perturbations(p: Any) -> tuple[list[str], list[float]]:
    """``pbt.perturb`` and ``pbt.factors`` read: the settings perturbed and the factors one is
    drawn from (:class:`lwh.schema.PbtSchema`), read here only.

    Raises:
        ConfigError: an unknown setting, or a factor that is not a positive number.
    """
    perturb = [k.strip() for k in p.perturb.split(",") if k.strip()]
    unknown = [k for k in perturb if k not in PBT_SETTINGS]
    if unknown:
        raise ConfigError(
            f"pbt.perturb={p.perturb!r}: {', '.join(unknown)} cannot be perturbed; "
            f"choose from {', '.join(PBT_SETTINGS)}"
        )
    try:
        factors = [float(f) for f in p.factors.split(",")]
    except ValueError:
        raise ConfigError(f"pbt.factors={p.factors!r} must be comma-separated numbers") from None
    if not factors or any(not f > 0 for f in factors):
        raise ConfigError(f"pbt.factors={p.factors!r} must be positive numbers")
    return perturb, factors


def _check_pbt(run: ConfigSchema, config: Any) -> None:
    """``pbt.*``: a positive interval or 0, a quantile in (0, 0.5], known settings, positive
    factors; on an algorithm whose runner takes part (:attr:`lwh.algos.AlgoSpec.pbt`)."""
    p = run.pbt
    if p.interval == 0:
        return
    if p.interval < 0:
        raise ConfigError(f"pbt.interval={p.interval} must be >= 0 (0: off)")
    if not 0.0 < p.quantile <= 0.5:
        raise ConfigError(f"pbt.quantile={p.quantile} must be in (0, 0.5]")
    pbt_perturbations(p)
    algo = config.name
    if not ALGOS[algo].can_pbt(config):
        able = [name for name, spec in ALGOS.items() if spec.pbt is not None]
        runner = getattr(config, "runner", None)
        which = f"algo={algo}" + (f" with algo.runner={runner}" if runner is not None else "")
        raise ConfigError(
            f"pbt.interval={p.interval}: PBT copies members within a population, which {which} "
            f"does not; algorithms that do (sync runner): {', '.join(able)}"
        )
    if p.interval < run.eval.every:
        raise ConfigError(
            f"pbt.interval={p.interval} is shorter than eval.every={run.eval.every}: PBT acts at evaluations"
        )


def validate(cfg: DictConfig) -> Settings:
    """Check every value and return :class:`Settings`.

    Raises:
        ConfigError: naming the first bad key, its value and what is allowed.
    """
    run = _typed(cfg)
    a = cfg.algo
    _choice("algo.name", a.name, list(ALGOS))
    _choice("env", run.env.preset, [*PRESETS, GYM])
    gym_task = run.env.preset == GYM
    prior = run.prior.name
    _choice("prior", prior, [*(GYM_PRIORS if gym_task else PRIORS), "none"])
    if not gym_task:
        _choice("reward", run.reward.name, list(REWARD_SCHEMES))
    _choice("tracking", run.tracking.backend, ["mlflow", "none"])
    uri_key = "tracking.tracking_uri" if run.tracking.tracking_uri else "MLFLOW_TRACKING_URI"
    try:  # the URI would land in the params and the logs
        refuse_credentials(run.tracking.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI"), uri_key)
    except CredentialsInUriError as err:
        raise ConfigError(str(err)) from None
    check_bounds(run)
    try:
        engine = resolve_engine(run.engine.name, run.engine.device)
    except ValueError as err:
        raise ConfigError(f"engine={run.engine.name} engine.device={run.engine.device}: {err}") from None
    spec = ALGOS[a.name]
    if engine.name not in spec.engines:
        raise ConfigError(f"algo={a.name} runs on engine={'/'.join(spec.engines)}, not engine={engine.name}")
    if gym_task and not engine.is_numpy:
        raise ConfigError(f"env=gym runs on engine=numpy (gymnasium's envs), not engine={engine.name}")
    try:
        fields = OmegaConf.to_container(a, resolve=True)
        assert isinstance(fields, dict)
        settings = Settings(dataclasses.replace(run, algo=spec.config_class(**fields)))
        settings.naive_legs  # noqa: B018 - NaiveLegs checks its switches
        overrides = run.env.overrides
        if gym_task:
            if overrides:
                raise ValueError(f"env.overrides={overrides} apply to the UAV simulator, not env=gym")
            task = GymTask(run.env.id)
            if prior != "none" and GYM_PRIORS[prior].task != task.id:
                raise ValueError(
                    f"prior={prior} is written for {GYM_PRIORS[prior].task}, not env.id={task.id}"
                )
        else:
            if run.env.id is not None:
                raise ValueError(f"env.id={run.env.id!r} applies to env=gym, not env={run.env.preset}")
            make_params(run.env.preset, **overrides)
    except TypeError as err:
        raise ConfigError(f"algo={a.name}: {err}") from None
    except ValueError as err:
        raise ConfigError(str(err)) from None
    _check_pbt(run, settings.algo)
    # The algorithm's own checks, and its runner's learning rule (a network that does not fit
    # the task, a loss that is not a scalar), where its factory has one.
    rule = getattr(spec.make, "check_learning_rule", None)
    for check in (spec.check, rule):
        if check is None:
            continue
        try:
            check(settings.algo, settings.context)
        except ValueError as err:
            raise ConfigError(f"algo={a.name}: {err}" if check is rule else str(err)) from None
    return settings


def flatten(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config as ``{dotted.key: value}``, with each group's choice under its
    group name (``algo``, ``prior``, ``reward``, ``env``) as well; ``engine=auto`` as the
    engine and device it picks on this machine."""
    tree = OmegaConf.to_container(cfg, resolve=True)
    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict) and node:
            for k, v in node.items():
                walk(v, f"{prefix}.{k}" if prefix else str(k))
        else:
            flat[prefix] = node

    walk(tree, "")
    if flat.get("engine.name") == "auto":  # keyed and logged as what it resolves to here
        engine = resolve_engine("auto", str(flat.get("engine.device", "auto")))
        flat["engine.name"], flat["engine.device"] = engine.name, engine.device
    flat["algo"] = cfg.algo.name
    flat["prior"] = cfg.prior.name
    flat["reward"] = cfg.reward.name
    flat["env"] = cfg.env.preset
    return flat
