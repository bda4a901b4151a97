"""The one seam between the training loop and the algorithms.

The loop (``lwh.train``) knows only :class:`Runner` and :data:`ALGOS`. An algorithm is a
module with a config dataclass (the single source of its defaults, and the schema Hydra
validates its ``conf/algo/<name>.yaml`` against) and a factory ``make(config, ctxs) ->
Runner`` that trains a population of runs alike but for seed, sigma_h and beta (a single
run is a population of one); :func:`register_algo` adds it. Adding an algorithm touches its module, its yaml
and the registration in ``lwh/algos/__init__.py``, nothing else.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium.vector import AutoresetMode

from lwh.envs.gym_task import GymTask, GymVectorEnv
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.identity import MEMBER_FIELDS  # the RunContext fields in which members may differ
from lwh.priors import NaiveLegs, make_gym_prior, make_prior
from lwh.rollout import BatchPolicy


@dataclass(frozen=True)
class RunContext:
    """What every algorithm gets besides its own config: the task, the prior, the seed.

    Attributes:
        prior: a prior's name, or ``"none"``.
        sigma_h: the prior's spread (a standard deviation unless ``sigma_is_variance``).
        beta: the prior's decay rate (eq. 25), for algorithms that decay it.
        num_envs: J, envs (or workers) of the run.
        params: the simulator's parameters (None on a gymnasium task).
        env_preset, env_overrides: what ``params`` was made from (demonstration sets are
            keyed by them); ``"gym"`` and ``(("id", <env id>),)`` on a gymnasium task.
        task: the gymnasium task (``env=gym``), None on the UAV simulator.
    """

    params: NavParams | None
    reward: str
    prior: str
    sigma_h: float
    sigma_is_variance: bool
    naive_legs: NaiveLegs
    beta: float
    num_envs: int
    seed: int
    env_preset: str = "paper"
    env_overrides: tuple[tuple[str, Any], ...] = ()
    task: GymTask | None = None

    @property
    def obs_dim(self) -> int:
        """Observation size."""
        return self.task.obs_dim if self.task is not None else self.params.obs_dim  # type: ignore[union-attr]

    @property
    def act_dim(self) -> int:
        """Action size (2 on the UAV: steer, throttle)."""
        return self.task.act_dim if self.task is not None else 2

    def make_env(self, num_envs: int) -> UavNavVectorEnv | GymVectorEnv:
        """``num_envs`` training envs with same-step autoreset (actions in [-1, 1])."""
        if self.task is not None:
            return self.task.make_vector(num_envs)
        return UavNavVectorEnv(
            num_envs, preset=self.params, reward=self.reward, autoreset_mode=AutoresetMode.SAME_STEP
        )

    def make_prior(self) -> Any:
        """A fresh prior of this run (None for ``prior=none``)."""
        if self.prior == "none":
            return None
        if self.task is not None:
            return make_gym_prior(self.prior, self.task.id, self.sigma_h, self.sigma_is_variance)
        assert self.params is not None
        return make_prior(self.prior, self.params, self.sigma_h, self.sigma_is_variance, self.naive_legs)


def check_population(ctxs: list[RunContext]) -> None:
    """Raise ValueError unless the runs can train as one population: at least one, and all
    alike except in :data:`MEMBER_FIELDS`."""
    if not ctxs:
        raise ValueError("a population needs at least one member")
    first = ctxs[0]
    for ctx in ctxs[1:]:
        for f in dataclasses.fields(RunContext):
            if f.name not in MEMBER_FIELDS and getattr(ctx, f.name) != getattr(first, f.name):
                raise ValueError(
                    f"members of a population may differ only in {', '.join(MEMBER_FIELDS)}; "
                    f"they differ in {f.name}"
                )


@runtime_checkable
class Runner(Protocol):
    """The algorithm side of a population of K runs (K = 1: a single run), driven by the
    loop in ``lwh.train``. Members are addressed by their index among the current ones;
    all of them step together.
    """

    @property
    def members(self) -> int:
        """K, the members still training."""
        ...

    @property
    def global_steps(self) -> int:
        """Env steps of each member so far, over all its envs."""
        ...

    def iterate(self) -> list[dict[str, float]]:
        """Collect and update once; each member's update metrics (``loss/...``; an empty
        dict when there are none this time), averaged by the loop. A member whose update
        went non-finite (weights, loss or actions) must report a non-finite ``loss/...``
        value: the loop then ends it FAILED and removes it."""
        ...

    def remove(self, members: list[int]) -> None:
        """Go on without these members; the others keep their state exactly."""
        ...

    def log_metrics(self) -> list[dict[str, float]]:
        """Each member's metrics of the interval since the last call (``train/...``)."""
        ...

    def eval_policy(self, k: int) -> BatchPolicy:
        """Member k's learned policy to evaluate (deterministic: its mean action)."""
        ...

    def state_dict(self, k: int) -> dict[str, Any]:
        """Everything member k needs to continue (numpy arrays, tensors and plain values
        only): the same as a run of that member alone holds, so that either can resume it."""
        ...

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member from its :meth:`state_dict` (one per member)."""
        ...

    def close(self) -> None:
        """Stop training and release workers and files. The loop calls it when the step
        budget is reached (before the final evaluation and checkpoint), and again on the way
        out, also after an error: it must be idempotent, and ``eval_policy`` and
        ``state_dict`` must still work after it."""
        ...


class PopulationBase:
    """What every population runner keeps: its members' contexts (``ctxs``) and the env
    steps each has taken (``steps``), with the :class:`Runner` properties over them."""

    ctxs: list[RunContext]
    steps: int

    @property
    def members(self) -> int:
        """K."""
        return len(self.ctxs)

    @property
    def global_steps(self) -> int:
        """Env steps of each member, over its J envs."""
        return self.steps


class SoloRunner(Protocol):
    """One run of an algorithm that cannot batch members (``Lockstep`` makes a population
    of them): the :class:`Runner` methods for a single member."""

    @property
    def global_steps(self) -> int:
        """Env steps so far."""
        ...

    def iterate(self) -> dict[str, float]:
        """Collect and update once."""
        ...

    def log_metrics(self) -> dict[str, float]:
        """Metrics since the last call."""
        ...

    def eval_policy(self) -> BatchPolicy:
        """The learned policy's mean action."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict`."""
        ...

    def close(self) -> None:
        """Stop and release (idempotent)."""
        ...


class Lockstep:
    """A population of single runs stepped one after another: the :class:`Runner`
    interface for algorithms that cannot batch members (the async runner, plugins)."""

    def __init__(self, runners: list[SoloRunner]):
        self.runners = list(runners)

    @property
    def members(self) -> int:
        """K."""
        return len(self.runners)

    @property
    def global_steps(self) -> int:
        """The members' step count (they step together)."""
        return min(r.global_steps for r in self.runners)

    def iterate(self) -> list[dict[str, float]]:
        """Iterate each member once."""
        return [r.iterate() for r in self.runners]

    def remove(self, members: list[int]) -> None:
        """Close and drop these members."""
        for m in members:
            self.runners[m].close()
        self.runners = [r for m, r in enumerate(self.runners) if m not in set(members)]

    def log_metrics(self) -> list[dict[str, float]]:
        """Each member's metrics."""
        return [r.log_metrics() for r in self.runners]

    def eval_policy(self, k: int) -> BatchPolicy:
        """Member k's policy."""
        return self.runners[k].eval_policy()

    def state_dict(self, k: int) -> dict[str, Any]:
        """Member k's state."""
        return self.runners[k].state_dict()

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Each member's state."""
        if len(states) != len(self.runners):
            raise ValueError(f"got {len(states)} member states for {len(self.runners)} members")
        for r, state in zip(self.runners, states, strict=True):
            r.load_state_dict(state)

    def close(self) -> None:
        """Close every member."""
        for r in self.runners:
            r.close()


def solo(make_one: Callable[[Any, RunContext], SoloRunner]) -> Callable[[Any, list[RunContext]], Runner]:
    """A population factory from a single-run factory (members run in :class:`Lockstep`)."""

    def make(config: Any, ctxs: list[RunContext]) -> Runner:
        check_population(ctxs)
        return Lockstep([make_one(config, ctx) for ctx in ctxs])

    return make


@dataclass(frozen=True)
class AlgoSpec:
    """A registered algorithm.

    Attributes:
        defaults: an instance of its config dataclass holding its defaults.
        make: ``make(config, ctxs)`` builds the runner of a population of runs (one
            :class:`RunContext` per member; one for a single run).
        check: ``check(config, ctx)`` raises ValueError for settings that cannot work
            together (run before anything is written); optional.
        shareable: ``shareable(config)``: whether runs of this config gain from training as
            one population (the launcher then groups them); default: yes.
    """

    name: str
    defaults: Any
    make: Callable[[Any, list[RunContext]], Runner]
    check: Callable[[Any, RunContext], None] | None = None
    shareable: Callable[[Any], bool] | None = None

    @property
    def config_class(self) -> type:
        """The config dataclass."""
        return type(self.defaults)

    def can_share(self, config: Any) -> bool:
        """Whether runs of ``config`` may be grouped into populations."""
        return True if self.shareable is None else bool(self.shareable(config))


#: The algorithms by ``algo.name``.
ALGOS: dict[str, AlgoSpec] = {}


def register_algo(
    name: str,
    defaults: Any,
    make: Callable[[Any, list[RunContext]], Runner],
    check: Callable[[Any, RunContext], None] | None = None,
    shareable: Callable[[Any], bool] | None = None,
) -> AlgoSpec:
    """Register an algorithm; its config dataclass becomes its schema.

    ``lwh.config.register_configs()`` stores ``defaults`` in Hydra's ConfigStore as
    ``algo/<name>_schema`` (register before it runs), which ``conf/algo/<name>.yaml`` lists
    first in its defaults, so Hydra rejects unknown keys and wrongly typed values of that
    option, and the dataclass's defaults are the only ones. An algorithm written for one run
    at a time registers ``solo(make_one)``.
    """
    if not dataclasses.is_dataclass(defaults) or isinstance(defaults, type):
        raise TypeError(f"defaults of {name!r} must be a dataclass instance, got {defaults!r}")
    if getattr(defaults, "name", name) != name:
        raise ValueError(f"defaults of {name!r} carry name={defaults.name!r}")
    spec = AlgoSpec(name, defaults, make, check, shareable)
    ALGOS[name] = spec
    return spec


def seed_stream(seed: int, *tags: int) -> np.random.Generator:
    """A generator for one purpose of a run (``tags`` name it), independent of the others."""
    return np.random.default_rng(np.random.SeedSequence([seed, *tags]))
