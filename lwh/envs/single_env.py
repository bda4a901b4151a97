"""``UavNavEnv``: one navigation env, the batched core at N = 1."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from lwh.engine import Engine, resolve_engine
from lwh.envs.batch import NavBatch
from lwh.envs.params import NavParams, make_params
from lwh.envs.render import render_frame
from lwh.envs.scenario import Scenario
from lwh.envs.vector_env import action_space, check_actions, observation_space


class UavNavEnv(gym.Env):
    """One UAV navigation env; see :class:`~lwh.envs.vector_env.UavNavVectorEnv` for the task.

    The same :class:`NavBatch` core at ``num_envs=1``, so a vector env and N single envs
    seeded ``s, s+1, ...`` (or given the same scenarios) produce the same episodes.
    ``reset(options={"scenario": sc})`` places a task.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        preset: str | NavParams = "paper",
        reward: str = "sparse",
        render_mode: str | None = None,
        engine: str | Engine = "numpy",
        device: str = "cpu",
        **overrides: Any,
    ):
        self.params = make_params(preset, **overrides)
        self.engine = engine if isinstance(engine, Engine) else resolve_engine(engine, device)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'rgb_array'")
        self.render_mode = render_mode
        self.batch = NavBatch(
            self.params, reward, 1, track_trails=render_mode is not None, engine=self.engine
        )
        self.observation_space = observation_space(self.params)
        self.action_space = action_space()
        self._needs_reset = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new task: a random one, or ``options["scenario"]``."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"scenario"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid: ['scenario']")
        self.batch.rngs[0] = self.np_random
        scenario = options.get("scenario")
        self.batch.reset_envs(np.zeros(1, dtype=np.int64), None if scenario is None else [scenario])
        self._needs_reset = False
        b = self.batch
        position = self.engine.xp.asarray(b.position[0], copy=True)
        info = {"position": position, "heading": float(b.heading[0]), "speed": float(b.speed[0])}
        return b.observation()[0], info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step; after the episode ends, call reset()."""
        if self._needs_reset:
            raise gym.error.ResetNeeded("call reset() before step() (and after an episode ends)")
        act = check_actions(action, (2,), self.engine)
        obs, reward, terminated, truncated, info = self.batch.step(act[None, :])
        self._needs_reset = bool(terminated[0] or truncated[0])
        single = {
            "position": info["position"][0],
            "heading": float(info["heading"][0]),
            "speed": float(info["speed"][0]),
            **{k: bool(info[k][0]) for k in ("success", "crash", "lost", "time_limit")},
        }
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single

    def scenario(self) -> Scenario:
        """The task being run (as at its reset)."""
        return self.batch.scenario(0)

    def render(self) -> np.ndarray | None:
        """A top-down RGB frame (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        return render_frame(self.batch, 0)
