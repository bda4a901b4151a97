"""The run-level config schema: every key outside ``algo``, its type, default and allowed range.

These dataclasses are the only place a run-level default lives: ``conf/config.yaml`` and the
group options (``conf/prior``, ``conf/reward``, ``conf/env``, ``conf/tracking``) carry only
their defaults list and each option's own differences from the schema. Each ``algo/`` option
is described by its algorithm's config dataclass instead (``lwh.algos``).

A bounded field carries its bound in its metadata, read by ``lwh.config.validate``:
``{"ge": low}`` (value >= low) or ``{"gt": low}`` (value > low); ``"ge_when": (key, value)``
relaxes ``gt`` to ``ge`` while that dotted key holds that value.

This module imports no training code (analysis reads :attr:`EvalSchema.seed` from it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from lwh.runs.fields import neutral


@dataclass
class PriorSchema:
    """``prior.*``: the helper policy (``prior=<name>`` picks it; ``none``: no prior)."""

    name: str = "senavo"
    #: Read ``sigma_h`` as the prior's variance instead of its standard deviation.
    sigma_is_variance: bool = False
    #: Naive-Pri: the first leg it flies; ``east_west`` is the released code's order.
    first_leg: str = "north_south"
    #: Naive-Pri: reset its tolerances each episode; false keeps them across episodes, as
    #: the released code does.
    reset_each_episode: bool = True
    #: Naive-Pri: the map side that turns the observed distance back into metres; null: the
    #: simulator's own (period x cells); 3000: the released code's.
    map_size_m: float | None = None


@dataclass
class RewardSchema:
    """``reward.*``: the reward scheme (``lwh.envs.rewards.REWARD_SCHEMES``)."""

    name: str = "sparse"


@dataclass
class EnvSchema:
    """``env.*``: a simulator preset (``lwh.envs.params.PRESETS``), or ``gym``: a gymnasium task."""

    preset: str = "paper"
    #: Any ``lwh.envs.NavParams`` field over the preset's, e.g. ``+env.overrides.scope_m=150``.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: ``env=gym``: the gymnasium env id.
    id: str | None = None


@dataclass
class EngineSchema:
    """``engine.*``: the array library the run computes with (``lwh.engine``): ``numpy`` (the
    CPU default) or ``torch`` (``device``: ``cpu``, ``cuda``, ``cuda:N``); ``auto`` picks
    torch on the first GPU where one is present, numpy otherwise. The run key holds the
    resolved name; the device is placement (a run may resume on another one)."""

    name: str = neutral("numpy")
    device: str = "cpu"


@dataclass
class TrackingSchema:
    """``tracking.*``: where the run's params, metrics and artifacts go (``none``: nowhere)."""

    backend: str = "mlflow"
    #: null: ``$MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<launch dir>/mlflow.db``.
    tracking_uri: str | None = None
    experiment: str = "lwh"
    #: Buffered metrics are written to the store at most this often, seconds.
    flush_every_s: float = field(default=30.0, metadata={"ge": 0.0})


@dataclass
class TrainSchema:
    """``train.*``: the step budget and its schedule, in env steps over all envs."""

    #: T_max.
    total_steps: int = field(default=14_000_000, metadata={"ge": 1})
    #: J, the envs (or workers) of a run.
    num_envs: int = field(default=16, metadata={"ge": 1})
    #: Interval of the ``train/`` and ``loss/`` metrics.
    log_every: int = field(default=20_000, metadata={"ge": 1})
    checkpoint_every: int = field(default=1_000_000, metadata={"ge": 1})
    torch_threads: int = field(default=1, metadata={"ge": 1})
    #: A run directory (or checkpoint file) to continue.
    resume_from: str | None = None


@dataclass
class EvalSchema:
    """``eval.*``: the evaluation of the learned policy's mean action (``lwh.evaluation``)."""

    every: int = field(default=500_000, metadata={"ge": 1})
    episodes: int = field(default=100, metadata={"ge": 1})
    #: The evaluation tasks' seed: the same for every run, algorithm and training seed.
    seed: int = field(default=20_240_601, metadata={"ge": 0})
    #: Final-evaluation episodes kept as an artifact and plotted.
    trajectories: int = field(default=8, metadata={"ge": 0})


@dataclass
class SweepSchema:
    """``sweep.*``: which sweep launched the run (set by ``hydra/sweeper=grid``; recorded as
    tags, outside the run key) and whether a re-run reuses earlier runs."""

    name: str = ""  # the preset
    variant: str = ""  # the sweep command's settings besides the grid
    cell: str = ""  # the run's place on the grid
    args: str = ""  # the sweep command's overrides, a JSON list (`experiments status` reads it)
    #: Set by ``hydra/sweeper=optuna`` on a trial's job: its study, its trial number and the
    #: study's MLflow parent run (the trial's run is its child).
    study: str = ""
    trial: int = -1
    parent_run: str = ""
    #: The study's storage URL and its pruner (JSON, with the metric it judges), for the
    #: trial's evaluations to be reported to it (``lwh.tune.prune``).
    storage: str = ""
    pruner: str = ""
    #: In a multirun, skip runs that finished before (same run key, same MLflow experiment)
    #: and resume interrupted ones; false trains every job anew.
    reuse: bool = True


@dataclass
class PbtSchema:
    """``pbt.*``: population-based training (``lwh.train.pbt``; ``pbt=truncation``). Every
    ``interval`` env steps, at the evaluation then due, the members of a population whose
    ``metric`` is in the bottom ``quantile`` take the weights, the optimizer state and the
    settings of a member of the top ``quantile`` (drawn with ``seed``) and multiply each
    setting of ``perturb`` by one of ``factors`` (drawn alike). 0: off. Every value is
    neutral at its default: runs without PBT keep their keys."""

    interval: int = neutral(0)
    quantile: float = neutral(0.25)
    metric: str = neutral("eval/success_rate")
    #: The settings that are perturbed, comma-separated: sigma_h, beta, lr, entropy_coef
    #: (all four are copied).
    perturb: str = neutral("sigma_h,beta")
    #: The factors one is drawn from, comma-separated.
    factors: str = neutral("0.8,1.25")
    seed: int = neutral(0)


@dataclass
class ConfigSchema:
    """One training run (``conf/config.yaml``, Hydra's ``base_config``). Defaults are the
    paper's Table II (SPEC section 4)."""

    #: Each algo/ option is validated by its own schema (the algorithm's config dataclass).
    algo: Any = MISSING
    prior: PriorSchema = field(default_factory=PriorSchema)
    reward: RewardSchema = field(default_factory=RewardSchema)
    env: EnvSchema = field(default_factory=EnvSchema)
    engine: EngineSchema = field(default_factory=EngineSchema)
    tracking: TrackingSchema = field(default_factory=TrackingSchema)
    train: TrainSchema = field(default_factory=TrainSchema)
    eval: EvalSchema = field(default_factory=EvalSchema)
    sweep: SweepSchema = field(default_factory=SweepSchema)
    pbt: PbtSchema = field(default_factory=PbtSchema)
    seed: int = field(default=0, metadata={"ge": 0})
    #: The prior's standard deviation (``prior.sigma_is_variance`` reads it as a variance);
    #: > 0 with a prior, >= 0 without one (unused then).
    sigma_h: float = field(default=0.4, metadata={"gt": 0.0, "ge_when": ("prior.name", "none")})
    #: The prior's decay rate (eq. 25); 0: no decay.
    beta: float = field(default=5e-5, metadata={"ge": 0.0})
