"""Standard gymnasium tasks with a continuous action box (``env=gym env.id=...``), seen by
the algorithms the way they see the UAV simulator: a vector env whose actions lie in
[-1, 1]^A (clipped, then mapped linearly onto the task's box), same-step autoreset with the
episode's final observation in ``info["final_obs"]`` as an (N, D) array, and
``info["success"]``: the episode ended by the task's own termination (MountainCar's goal;
never for a task that only truncates, such as Pendulum).

Vectorised with gymnasium's own ``SyncVectorEnv``. These envs cannot be saved mid-episode:
a run on a gym task resumes its learner exactly and starts fresh episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode


def check_gym_id(env_id: str | None) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, or ValueError saying what is wrong."""
    if not env_id:
        raise ValueError("env=gym needs env.id, a registered gymnasium env (env.id=Pendulum-v1, say)")
    try:
        return gym.spec(env_id)
    except gym.error.Error as err:
        raise ValueError(f"env.id={env_id!r} is not a registered gymnasium env ({err})") from None


@dataclass(frozen=True)
class GymTask:
    """A gymnasium task by id."""

    id: str

    def __post_init__(self) -> None:
        check_gym_id(self.id)
        act, obs = self.spaces
        if not isinstance(act, gym.spaces.Box) or len(act.shape) != 1:
            raise ValueError(f"env.id={self.id!r} has action space {act}; a continuous 1-D Box is needed")
        if not np.all(np.isfinite(act.low)) or not np.all(np.isfinite(act.high)):
            raise ValueError(f"env.id={self.id!r} has an unbounded action box {act}")
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ValueError(f"env.id={self.id!r} has observation space {obs}; a 1-D Box is needed")

    @cached_property
    def spaces(self) -> tuple[gym.spaces.Box, gym.spaces.Box]:
        """(action space, observation space) of one env."""
        env = gym.make(self.id)
        try:
            return env.action_space, env.observation_space  # type: ignore[return-value]
        finally:
            env.close()

    @property
    def obs_dim(self) -> int:
        """Observation size."""
        return int(self.spaces[1].shape[0])

    @property
    def act_dim(self) -> int:
        """Action size."""
        return int(self.spaces[0].shape[0])

    def make_vector(self, num_envs: int) -> GymVectorEnv:
        """``num_envs`` envs of this task."""
        return GymVectorEnv(self, num_envs)


class GymVectorEnv:
    """``SyncVectorEnv`` of a task, speaking the algorithms' conventions (module docstring)."""

    batch = None  # no saveable simulator state (see the module docstring)

    def __init__(self, task: GymTask, num_envs: int):
        self.task, self.num_envs = task, num_envs
        self.env = gym.make_vec(
            task.id, num_envs=num_envs, vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        )  # fmt: skip
        box = task.spaces[0]
        self.low, self.high = box.low.astype(np.float64), box.high.astype(np.float64)

    def reset(self, *, seed: int | list[int] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (env i seeded ``seed + i`` for an int)."""
        if isinstance(seed, (int, np.integer)):
            seed = [int(seed) + i for i in range(self.num_envs)]
        obs, info = self.env.reset(seed=seed)
        return np.asarray(obs, dtype=np.float32), info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step with actions in [-1, 1] (clipped, then mapped onto the task's box)."""
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1), -1.0, 1.0)
        a = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        obs, reward, terminated, truncated, info = self.env.step(a.astype(np.float32))
        obs = np.asarray(obs, dtype=np.float32)
        done = terminated | truncated
        out = {"success": np.asarray(terminated, dtype=bool)}
        if done.any():
            final = obs.copy()
            for i in np.flatnonzero(done):
                final[i] = info["final_obs"][i]
            out["final_obs"] = final
        return obs, np.asarray(reward, dtype=np.float32), terminated, truncated, out

    def close(self) -> None:
        """Close the envs (idempotent)."""
        self.env.close()
