"""A run's context: its task, prior and seed, from which the algorithms build their envs and
priors (``lwh.config`` makes it from the settings).

It lives below the algorithms: ``lwh.algos`` takes one :class:`RunContext` per member, and
the registry names it for typing only, so that the seam between the loop and the
algorithms imports neither the simulator nor the priors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gymnasium.vector import AutoresetMode

from lwh.engine import NUMPY, Engine
from lwh.envs.gym_task import GymTask, GymVectorEnv
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.priors import NaiveLegs, make_gym_prior, make_prior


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
        engine: the array library and device the run computes with (``engine=``).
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
    engine: Engine = NUMPY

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
            num_envs,
            preset=self.params,
            reward=self.reward,
            autoreset_mode=AutoresetMode.SAME_STEP,
            engine=self.engine,
        )

    def make_prior(self) -> Any:
        """A fresh prior of this run (None for ``prior=none``)."""
        if self.prior == "none":
            return None
        if self.task is not None:
            return make_gym_prior(self.prior, self.task.id, self.sigma_h, self.sigma_is_variance)
        assert self.params is not None
        return make_prior(self.prior, self.params, self.sigma_h, self.sigma_is_variance, self.naive_legs)
