"""Scripted helpers for standard gymnasium tasks, with the rule priors' interface (a diagonal
Gaussian per action dimension, from the observation only), so LwH, POfD and DDPGfD can be
checked on tasks with published scores."""

from __future__ import annotations

import numpy as np

from lwh.priors.rules import prior_std


class MomentumPrior:
    """MountainCarContinuous-v0: push in the direction of the velocity (full force; right
    when at rest), which pumps energy into the swing and reaches the flag.

    Args:
        sigma_h: the spread (a standard deviation unless ``sigma_is_variance``).
    """

    task = "MountainCarContinuous-v0"

    def __init__(self, sigma_h: float = 0.4, sigma_is_variance: bool = False):
        self.std = prior_std(sigma_h, sigma_is_variance)

    def __call__(self, obs: np.ndarray, episode_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation, (N, 1) each: obs[:, 1] is the velocity."""
        mean = np.where(obs[:, 1:2] >= 0.0, 1.0, -1.0)
        return mean, np.full_like(mean, self.std)

    def state_dict(self) -> dict[str, np.ndarray]:
        """No state."""
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """No state."""


#: Priors for gymnasium tasks, by name; each knows the one task it is written for.
GYM_PRIORS: dict[str, type[MomentumPrior]] = {"momentum": MomentumPrior}


def make_gym_prior(name: str, env_id: str, sigma_h: float, sigma_is_variance: bool = False) -> MomentumPrior:
    """The gym prior ``name`` for task ``env_id``.

    Raises:
        ValueError: an unknown name, or a prior written for another task.
    """
    if name not in GYM_PRIORS:
        raise ValueError(f"prior={name!r} is not a prior for gymnasium tasks; valid: {sorted(GYM_PRIORS)}")
    cls = GYM_PRIORS[name]
    if cls.task != env_id:
        raise ValueError(f"prior={name} is written for {cls.task}, not env.id={env_id}")
    return cls(sigma_h, sigma_is_variance)
