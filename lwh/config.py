"""Typed configuration: the schema Hydra validates against, and the checks on values.

The dataclasses are registered in Hydra's ConfigStore as ``base_config``; composition then
rejects unknown keys and wrongly typed values (a non-numeric step count, say). ``validate``
checks ranges and cross-field rules and turns the DictConfig into :class:`Settings`, the
only form library code sees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from lwh.algos.lwh import LwHConfig
from lwh.envs.params import PRESETS, NavParams, make_params
from lwh.envs.rewards import REWARD_SCHEMES
from lwh.priors import PRIORS, NaiveLegs


class ConfigError(ValueError):
    """A configuration value is out of range or inconsistent; the message names it."""


@dataclass
class AlgoSchema:
    name: str = "lwh"
    runner: str = "sync"
    use_prior: bool = True
    lr: float = 1e-4
    amsgrad: bool = True
    t_max: int = 20
    gamma: float = 0.99
    gae_lambda: float = 1.0
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.0
    decay_target: str = "variance"
    decay_clock: str = "worker"
    logprob: str = "behaviour"
    minibatches: int = 4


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
class ConfigSchema:
    algo: AlgoSchema = field(default_factory=AlgoSchema)
    prior: PriorSchema = field(default_factory=PriorSchema)
    reward: RewardSchema = field(default_factory=RewardSchema)
    env: EnvSchema = field(default_factory=EnvSchema)
    tracking: TrackingSchema = field(default_factory=TrackingSchema)
    train: TrainSchema = field(default_factory=TrainSchema)
    eval: EvalSchema = field(default_factory=EvalSchema)
    seed: int = 0
    sigma_h: float = 0.4
    beta: float = 5e-5


def register_configs() -> None:
    """Register the schema as ``base_config`` (the first entry of conf/config.yaml)."""
    ConfigStore.instance().store(name="base_config", node=ConfigSchema)


@dataclass(frozen=True)
class Settings:
    """A validated run configuration, in the types the library takes."""

    algo_name: str
    runner: str
    learner: LwHConfig
    prior: str
    naive_legs: NaiveLegs
    reward: str
    env_preset: str
    env_overrides: dict[str, Any]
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

    @property
    def params(self) -> NavParams:
        """The simulator parameters."""
        return make_params(self.env_preset, **self.env_overrides)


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
    _choice("algo.name", a.name, ["lwh", "a3c"])
    _choice("algo.runner", a.runner, ["sync", "async"])
    _choice("prior", p.name, [*PRIORS, "none"])
    _choice("reward", cfg.reward.name, list(REWARD_SCHEMES))
    _choice("env", cfg.env.preset, list(PRESETS))
    _choice("tracking", cfg.tracking.backend, ["mlflow", "none"])
    _at_least("sigma_h", cfg.sigma_h, 0.0, strict=a.use_prior)
    _at_least("beta", cfg.beta, 0.0)
    if a.use_prior and p.name == "none":
        raise ConfigError(f"algo={a.name} needs a prior; choose prior=senavo or prior=naive (or algo=a3c)")
    if not a.use_prior and p.name != "none":
        raise ConfigError(f"algo={a.name} learns without a prior; drop prior={p.name} (it would be ignored)")
    _at_least("algo.lr", a.lr, 0.0, strict=True)
    _at_least("algo.t_max", a.t_max, 1)
    _at_least("algo.minibatches", a.minibatches, 1)
    for key in ("gamma", "gae_lambda"):
        value = getattr(a, key)
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"algo.{key}={value!r} must lie in [0, 1]")
    _at_least("train.total_steps", t.total_steps, 1)
    _at_least("train.num_envs", t.num_envs, 1)
    _at_least("train.log_every", t.log_every, 1)
    _at_least("train.checkpoint_every", t.checkpoint_every, 1)
    _at_least("train.torch_threads", t.torch_threads, 1)
    _at_least("eval.every", e.every, 1)
    _at_least("eval.episodes", e.episodes, 1)
    _at_least("eval.trajectories", e.trajectories, 0)
    try:
        learner = LwHConfig(
            lr=a.lr,
            t_max=a.t_max,
            gamma=a.gamma,
            gae_lambda=a.gae_lambda,
            entropy_coef=a.entropy_coef,
            value_coef=a.value_coef,
            amsgrad=a.amsgrad,
            max_grad_norm=a.max_grad_norm,
            use_prior=a.use_prior,
            sigma_h=cfg.sigma_h,
            sigma_is_variance=p.sigma_is_variance,
            beta=cfg.beta,
            decay_target=a.decay_target,
            decay_clock=a.decay_clock,
            logprob=a.logprob,
            minibatches=a.minibatches,
        )
        legs = NaiveLegs(
            first_leg=p.first_leg, reset_each_episode=p.reset_each_episode, map_size_m=p.map_size_m
        )
        overrides = OmegaConf.to_container(cfg.env.overrides, resolve=True)
        make_params(cfg.env.preset, **overrides)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return Settings(
        algo_name=a.name,
        runner=a.runner,
        learner=learner,
        prior=p.name,
        naive_legs=legs,
        reward=cfg.reward.name,
        env_preset=cfg.env.preset,
        env_overrides=overrides,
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
    )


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
