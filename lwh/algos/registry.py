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
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from lwh.runs.fields import MEMBER_FIELDS  # the RunContext fields in which members may differ

if TYPE_CHECKING:
    # For annotations only: the seam imports neither the simulator nor the priors
    # (tests/test_import_graph.py checks it).
    from lwh.runs.context import RunContext
    from lwh.runs.rollout import BatchPolicy


def check_population(ctxs: list[RunContext]) -> None:
    """Raise ValueError unless the runs can train as one population: at least one, and all
    alike except in :data:`MEMBER_FIELDS`."""
    if not ctxs:
        raise ValueError("a population needs at least one member")
    first = ctxs[0]
    for ctx in ctxs[1:]:
        for f in dataclasses.fields(first):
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

    def datasets(self, k: int) -> list[dict[str, Any]]:
        """Member k's input datasets, which the loop records with the run
        (``Tracker.log_dataset`` keyword arguments: name, digest, source, profile, context);
        empty for an algorithm that learns from its own experience only."""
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

    def datasets(self, k: int) -> list[dict[str, Any]]:
        """None by default (an algorithm with demonstrations lists them)."""
        return []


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

    def datasets(self) -> list[dict[str, Any]]:
        """Its input datasets (see :meth:`Runner.datasets`)."""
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

    def datasets(self, k: int) -> list[dict[str, Any]]:
        """Member k's datasets."""
        return list(self.runners[k].datasets())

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
        engines: the engines (``lwh.engine``) its runner computes with; default numpy only.
        member_bytes: ``member_bytes(config, ctx)``, the device memory one member needs on
            a non-numpy engine (a population that would not fit is refused before it
            trains); optional.
        pbt: ``pbt(config)``: whether its runner, with this config, takes part in
            population-based training (``lwh.train.pbt``: it copies one member's weights,
            optimizer state and per-member settings into another); None: it does not.
    """

    name: str
    defaults: Any
    make: Callable[[Any, list[RunContext]], Runner]
    check: Callable[[Any, RunContext], None] | None = None
    shareable: Callable[[Any], bool] | None = None
    engines: tuple[str, ...] = ("numpy",)
    member_bytes: Callable[[Any, RunContext], int] | None = None
    pbt: Callable[[Any], bool] | None = None

    @property
    def config_class(self) -> type:
        """The config dataclass."""
        return type(self.defaults)

    def can_share(self, config: Any) -> bool:
        """Whether runs of ``config`` may be grouped into populations."""
        return True if self.shareable is None else bool(self.shareable(config))

    def can_pbt(self, config: Any) -> bool:
        """Whether runs of ``config`` can take part in population-based training."""
        return self.pbt is not None and bool(self.pbt(config))


#: The algorithms by ``algo.name``.
ALGOS: dict[str, AlgoSpec] = {}


def register_algo(
    name: str,
    defaults: Any,
    make: Callable[[Any, list[RunContext]], Runner],
    check: Callable[[Any, RunContext], None] | None = None,
    shareable: Callable[[Any], bool] | None = None,
    engines: tuple[str, ...] = ("numpy",),
    member_bytes: Callable[[Any, RunContext], int] | None = None,
    pbt: Callable[[Any], bool] | None = None,
) -> AlgoSpec:
    """Register an algorithm; its config dataclass becomes its schema. ``engines``: the
    engines its runner computes with (``engine=`` others is refused before anything runs);
    ``pbt``: whether a config of it supports ``pbt.*`` (:attr:`AlgoSpec.pbt`).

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
    spec = AlgoSpec(name, defaults, make, check, shareable, tuple(engines), member_bytes, pbt)
    ALGOS[name] = spec
    return spec


def seed_stream(seed: int, *tags: int) -> np.random.Generator:
    """A generator for one purpose of a run (``tags`` name it), independent of the others."""
    return np.random.default_rng(np.random.SeedSequence([seed, *tags]))
