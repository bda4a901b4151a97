"""Typed configuration: the schema Hydra validates against, and the checks on values.

The dataclasses are registered in Hydra's ConfigStore as ``base_config``; composition then
rejects unknown keys and wrongly typed values (a non-numeric step count, say). ``validate``
checks ranges and cross-field rules and turns the DictConfig into :class:`Settings`, the
only form library code sees.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from lwh.algos import ALGOS, RunContext
from lwh.envs.gym_task import GymTask
from lwh.envs.params import PRESETS, NavParams, make_params
from lwh.envs.rewards import REWARD_SCHEMES
from lwh.errors import ConfigError
from lwh.priors import GYM_PRIORS, PRIORS, NaiveLegs
from lwh.tracking.uri import CredentialsInUriError, refuse_credentials

#: ``env=gym``: a gymnasium task (``env.id``) instead of a simulator preset.
GYM = "gym"


@dataclass
class PriorSchema:
    name: str = "senavo"
    sigma_is_variance: bool = False
    first_leg: str = "north_south"
    reset_each_episode: bool = True
    map_size_m: float | None = None


@dataclass
class RewardSchema:
    name: str = "sparse"


@dataclass
class EnvSchema:
    preset: str = "paper"
    overrides: dict[str, Any] = field(default_factory=dict)
    id: str | None = None  # env=gym: a gymnasium env id


@dataclass
class TrackingSchema:
    backend: str = "mlflow"
    tracking_uri: str | None = None
    experiment: str = "lwh"
    flush_every_s: float = 30.0


@dataclass
class TrainSchema:
    total_steps: int = 14_000_000
    num_envs: int = 16
    log_every: int = 20_000
    checkpoint_every: int = 1_000_000
    torch_threads: int = 1
    resume_from: str | None = None


@dataclass
class EvalSchema:
    every: int = 500_000
    episodes: int = 100
    seed: int = 20_240_601
    trajectories: int = 8


@dataclass
class SweepSchema:
    """``sweep.*``: which sweep launched the run (set by ``hydra/sweeper=grid``; recorded as
    tags, outside the run key) and whether a re-run reuses earlier runs."""

    name: str = ""  # the preset
    variant: str = ""  # the sweep command's settings besides the grid
    cell: str = ""  # the run's place on the grid
    args: str = ""  # the sweep command's overrides, a JSON list (`experiments status` reads it)
    #: In a multirun, skip runs that finished before (same run key, same MLflow experiment)
    #: and resume interrupted ones; false trains every job anew.
    reuse: bool = True


@dataclass
class ConfigSchema:
    # Each algo/ option is validated by its own schema (the algorithm's config dataclass).
    algo: Any = MISSING
    prior: PriorSchema = field(default_factory=PriorSchema)
    reward: RewardSchema = field(default_factory=RewardSchema)
    env: EnvSchema = field(default_factory=EnvSchema)
    tracking: TrackingSchema = field(default_factory=TrackingSchema)
    train: TrainSchema = field(default_factory=TrainSchema)
    eval: EvalSchema = field(default_factory=EvalSchema)
    sweep: SweepSchema = field(default_factory=SweepSchema)
    seed: int = 0
    sigma_h: float = 0.4
    beta: float = 5e-5


def register_configs() -> None:
    """Register the schema as ``base_config`` (the first entry of conf/config.yaml); the
    algorithms' schemas (``algo/<name>_schema``) are registered with the algorithms."""
    ConfigStore.instance().store(name="base_config", node=ConfigSchema)


@dataclass(frozen=True)
class Settings:
    """A validated run configuration, in the types the library takes."""

    algo_name: str
    algo: Any  # the algorithm's config dataclass
    prior: str
    sigma_h: float
    sigma_is_variance: bool
    beta: float
    naive_legs: NaiveLegs
    reward: str
    env_preset: str
    env_overrides: dict[str, Any]
    env_id: str | None
    seed: int
    total_steps: int
    num_envs: int
    log_every: int
    checkpoint_every: int
    torch_threads: int
    resume_from: str | None
    eval_every: int
    eval_episodes: int
    eval_seed: int
    eval_trajectories: int
    tracking_backend: str
    tracking_uri: str | None
    experiment: str
    flush_every_s: float
    sweep_name: str = ""
    sweep_variant: str = ""
    sweep_cell: str = ""
    sweep_args: str = ""
    sweep_reuse: bool = True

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
        )


def _choice(key: str, value: Any, allowed: list[str]) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of {sorted(allowed)}")


def _at_least(key: str, value: float, low: float, strict: bool = False) -> None:
    if value < low or (strict and value == low):
        raise ConfigError(f"{key}={value!r} must be {'>' if strict else '>='} {low}")


def validate(cfg: DictConfig) -> Settings:
    """Check every value and return :class:`Settings`.

    Raises:
        ConfigError: naming the first bad key, its value and what is allowed.
    """
    a, p, t, e = cfg.algo, cfg.prior, cfg.train, cfg.eval
    _choice("algo.name", a.name, list(ALGOS))
    _choice("env", cfg.env.preset, [*PRESETS, GYM])
    gym_task = cfg.env.preset == GYM
    _choice("prior", p.name, [*(GYM_PRIORS if gym_task else PRIORS), "none"])
    if not gym_task:
        _choice("reward", cfg.reward.name, list(REWARD_SCHEMES))
    _choice("tracking", cfg.tracking.backend, ["mlflow", "none"])
    uri_key = "tracking.tracking_uri" if cfg.tracking.tracking_uri else "MLFLOW_TRACKING_URI"
    try:  # the URI would land in the params and the logs
        refuse_credentials(cfg.tracking.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI"), uri_key)
    except CredentialsInUriError as err:
        raise ConfigError(str(err)) from None
    _at_least("seed", cfg.seed, 0)
    _at_least("sigma_h", cfg.sigma_h, 0.0, strict=p.name != "none")
    _at_least("beta", cfg.beta, 0.0)
    _at_least("train.total_steps", t.total_steps, 1)
    _at_least("train.num_envs", t.num_envs, 1)
    _at_least("train.log_every", t.log_every, 1)
    _at_least("train.checkpoint_every", t.checkpoint_every, 1)
    _at_least("train.torch_threads", t.torch_threads, 1)
    _at_least("eval.every", e.every, 1)
    _at_least("eval.episodes", e.episodes, 1)
    _at_least("eval.trajectories", e.trajectories, 0)
    _at_least("eval.seed", e.seed, 0)
    _at_least("tracking.flush_every_s", cfg.tracking.flush_every_s, 0.0)
    spec = ALGOS[a.name]
    try:
        fields = OmegaConf.to_container(a, resolve=True)
        assert isinstance(fields, dict)
        algo = spec.config_class(**fields)
        legs = NaiveLegs(
            first_leg=p.first_leg, reset_each_episode=p.reset_each_episode, map_size_m=p.map_size_m
        )
        overrides = OmegaConf.to_container(cfg.env.overrides, resolve=True)
        if gym_task:
            if overrides:
                raise ValueError(f"env.overrides={overrides} apply to the UAV simulator, not env=gym")
            task = GymTask(cfg.env.id)
            if p.name != "none" and GYM_PRIORS[p.name].task != task.id:
                raise ValueError(
                    f"prior={p.name} is written for {GYM_PRIORS[p.name].task}, not env.id={task.id}"
                )
        else:
            if cfg.env.id is not None:
                raise ValueError(f"env.id={cfg.env.id!r} applies to env=gym, not env={cfg.env.preset}")
            make_params(cfg.env.preset, **overrides)
    except TypeError as err:
        raise ConfigError(f"algo={a.name}: {err}") from None
    except ValueError as err:
        raise ConfigError(str(err)) from None
    settings = Settings(
        algo_name=a.name,
        algo=algo,
        prior=p.name,
        sigma_h=float(cfg.sigma_h),
        sigma_is_variance=bool(p.sigma_is_variance),
        beta=float(cfg.beta),
        naive_legs=legs,
        reward=cfg.reward.name,
        env_preset=cfg.env.preset,
        env_overrides=overrides,
        env_id=cfg.env.id,
        seed=cfg.seed,
        total_steps=t.total_steps,
        num_envs=t.num_envs,
        log_every=t.log_every,
        checkpoint_every=t.checkpoint_every,
        torch_threads=t.torch_threads,
        resume_from=t.resume_from,
        eval_every=e.every,
        eval_episodes=e.episodes,
        eval_seed=e.seed,
        eval_trajectories=e.trajectories,
        tracking_backend=cfg.tracking.backend,
        tracking_uri=cfg.tracking.tracking_uri,
        experiment=cfg.tracking.experiment,
        flush_every_s=cfg.tracking.flush_every_s,
        sweep_name=cfg.sweep.name,
        sweep_variant=cfg.sweep.variant,
        sweep_cell=cfg.sweep.cell,
        sweep_args=cfg.sweep.args,
        sweep_reuse=cfg.sweep.reuse,
    )
    if spec.check is not None:
        try:
            spec.check(algo, settings.context)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    return settings


def flatten(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config as ``{dotted.key: value}``, with each group's choice under its
    group name (``algo``, ``prior``, ``reward``, ``env``) as well."""
    tree = OmegaConf.to_container(cfg, resolve=True)
    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict) and node:
            for k, v in node.items():
                walk(v, f"{prefix}.{k}" if prefix else str(k))
        else:
            flat[prefix] = node

    walk(tree, "")
    flat["algo"] = cfg.algo.name
    flat["prior"] = cfg.prior.name
    flat["reward"] = cfg.reward.name
    flat["env"] = cfg.env.preset
    return flat
