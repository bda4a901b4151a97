"""The one seam between the training loop and the algorithms.

The loop (``lwh.train``) knows only :class:`Runner` and :data:`ALGOS`. An algorithm is a
module with a config dataclass (the single source of its defaults, and the schema Hydra
validates its ``conf/algo/<name>.yaml`` against) and a factory ``make(config, ctx) ->
Runner``; :func:`register_algo` adds it. Adding an algorithm touches its module, its yaml
and the registration in ``lwh/algos/__init__.py``, nothing else.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from hydra.core.config_store import ConfigStore

from lwh.envs.params import NavParams
from lwh.priors import NaiveLegs, RulePrior, make_prior
from lwh.rollout import BatchPolicy


@dataclass(frozen=True)
class RunContext:
    """What every algorithm gets besides its own config: the task, the prior, the seed.

    Attributes:
        prior: a prior's name, or ``"none"``.
        sigma_h: the prior's spread (a standard deviation unless ``sigma_is_variance``).
        beta: the prior's decay rate (eq. 25), for algorithms that decay it.
        num_envs: J, envs (or workers) of the run.
    """

    params: NavParams
    reward: str
    prior: str
    sigma_h: float
    sigma_is_variance: bool
    naive_legs: NaiveLegs
    beta: float
    num_envs: int
    seed: int

    def make_prior(self) -> RulePrior | None:
        """A fresh prior of this run (None for ``prior=none``)."""
        if self.prior == "none":
            return None
        return make_prior(self.prior, self.params, self.sigma_h, self.sigma_is_variance, self.naive_legs)


@runtime_checkable
class Runner(Protocol):
    """A training run's algorithm side, driven by the loop in ``lwh.train``."""

    @property
    def global_steps(self) -> int:
        """Env steps taken so far, over all envs."""
        ...

    def iterate(self) -> dict[str, float]:
        """Collect and update once; the update's metrics (``loss/...``), averaged by the loop."""
        ...

    def log_metrics(self) -> dict[str, float]:
        """Metrics of the interval since the last call (``train/...``: episodes, schedules)."""
        ...

    def eval_policy(self) -> BatchPolicy:
        """The learned policy to evaluate (deterministic: its mean action)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue: numpy arrays, tensors and plain values only."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict`."""
        ...

    def close(self) -> None:
        """Stop training and release workers and files. The loop calls it when the step
        budget is reached (before the final evaluation and checkpoint), and again on the way
        out, also after an error: it must be idempotent, and ``eval_policy`` and
        ``state_dict`` must still work after it."""
        ...


@dataclass(frozen=True)
class AlgoSpec:
    """A registered algorithm.

    Attributes:
        defaults: an instance of its config dataclass holding its defaults.
        make: ``make(config, ctx)`` builds its runner.
        check: ``check(config, ctx)`` raises ValueError for settings that cannot work
            together (run before anything is written); optional.
    """

    name: str
    defaults: Any
    make: Callable[[Any, RunContext], Runner]
    check: Callable[[Any, RunContext], None] | None = None

    @property
    def config_class(self) -> type:
        """The config dataclass."""
        return type(self.defaults)


#: The algorithms by ``algo.name``.
ALGOS: dict[str, AlgoSpec] = {}


def register_algo(
    name: str,
    defaults: Any,
    make: Callable[[Any, RunContext], Runner],
    check: Callable[[Any, RunContext], None] | None = None,
) -> AlgoSpec:
    """Register an algorithm and its config schema (Hydra: ``algo/<name>_schema``).

    ``conf/algo/<name>.yaml`` lists ``<name>_schema`` first in its defaults, so Hydra rejects
    unknown keys and wrongly typed values of that option, and the dataclass's defaults are
    the only ones.
    """
    if not dataclasses.is_dataclass(defaults) or isinstance(defaults, type):
        raise TypeError(f"defaults of {name!r} must be a dataclass instance, got {defaults!r}")
    if getattr(defaults, "name", name) != name:
        raise ValueError(f"defaults of {name!r} carry name={defaults.name!r}")
    spec = AlgoSpec(name, defaults, make, check)
    ALGOS[name] = spec
    ConfigStore.instance().store(group="algo", name=f"{name}_schema", node=defaults)
    return spec


def seed_stream(seed: int, *tags: int) -> np.random.Generator:
    """A generator for one purpose of a run (``tags`` name it), independent of the others."""
    return np.random.default_rng(np.random.SeedSequence([seed, *tags]))
