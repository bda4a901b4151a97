"""``UavNavVectorEnv``: N navigation envs stepped as one batch of numpy arrays or torch tensors."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from lwh.engine import NUMPY, Engine, resolve_engine, to_numpy
from lwh.envs.batch import NavBatch
from lwh.envs.params import NavParams, make_params
from lwh.envs.render import render_frame
from lwh.envs.scenario import Scenario


def observation_space(params: NavParams) -> gym.spaces.Box:
    """The single-env observation box (bounds per SPEC section 1's layout)."""
    low = np.full(params.obs_dim, -1.0, dtype=np.float32)
    high = np.ones(params.obs_dim, dtype=np.float32)
    n = params.num_basic_rays
    low[:n] = 0.0
    low[n + 6 :] = 0.0
    # The goal distance can grow to the "lost" radius plus one step.
    far = params.lost_distance_m + params.max_speed_mps
    high[n] = np.float32(2.0 * (far / params.distance_scale_m - 0.5))
    return gym.spaces.Box(low, high, dtype=np.float32)


def action_space() -> gym.spaces.Box:
    """(steer, throttle) in [-1, 1]^2; actions outside are clipped by the env."""
    return gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def check_actions(actions: Any, shape: tuple[int, ...], engine: Engine = NUMPY) -> Any:
    """Actions as float64 arrays of ``engine`` of ``shape``; ValueError on a wrong shape or
    non-finite values."""
    xp = engine.xp
    act = engine.asarray(actions, dtype=xp.float64)
    if tuple(act.shape) != shape:
        raise ValueError(f"actions must have shape {shape}, got {tuple(act.shape)}")
    if not bool(xp.all(xp.isfinite(act))):
        raise ValueError("actions contain NaN or infinite values")
    return act


class UavNavVectorEnv(VectorEnv):
    """UAV navigation among cylindrical buildings, sparse reward (Wang et al., SPEC section 1).

    ## Description
    A UAV at fixed altitude flies from a start to a goal over a city of cylindrical
    buildings; buildings taller than the altitude are obstacles. Each reset draws new
    heights, a start and a goal. All N envs are stepped as one batch: numpy arrays
    (``engine="numpy"``, the default) or torch tensors on ``device`` (``engine="torch"``);
    observations, rewards, flags and ``info`` arrays come back as the engine's arrays.

    ## Action Space
    ``Box(-1, 1, (N, 2))``: steer (at most 45 degrees a step) and throttle; clipped.

    ## Observation Space
    ``Box((N, 22))`` float32:

    | index | content |
    |---|---|
    | 0..8 | basic range finders, -90 to +90 degrees, distance / scope |
    | 9 | 2 * (goal distance / (sqrt(2) * period * num_cells) - 0.5) |
    | 10, 11 | sin, cos of the goal bearing |
    | 12, 13 | sin, cos of the heading |
    | 14 | 2 * (speed / max_speed - 0.5) |
    | 15..21 | extra range finders |

    ## Rewards
    ``sparse`` (default): 1 on success; ``dense``; ``gymuav_sparse`` (see lwh.envs.rewards).

    ## Episode End
    Terminated on success (within the goal radius), crash, or lost (10 km from the goal);
    truncated at ``max_steps``. ``info`` has ``success``, ``crash``, ``lost``, ``time_limit``,
    ``position`` (m), ``heading`` (rad), ``speed`` (m/s), arrays over envs, describing the
    state the step ended in (before any autoreset).

    ## Autoreset
    ``SAME_STEP`` (default): a finished env is reset within the same ``step``; the returned
    observation is the new episode's first, and ``info["final_obs"]`` (N, 22) holds the last
    observation of the finished episodes where ``info["_final_obs"]`` is True.
    ``NEXT_STEP``: gymnasium's default convention. ``DISABLED``: reset with
    ``options={"reset_mask": mask}``.

    ## Arguments
    ``num_envs``, ``preset`` (``paper``, ``paper_text``, ``gymuav_v1``), ``reward``,
    ``autoreset_mode``, ``render_mode`` (``rgb_array``), ``engine`` (``numpy``, ``torch``,
    ``auto``), ``device`` (``cpu``, ``cuda``, ``cuda:N``), and any :class:`NavParams` field.
    Seeding: ``reset(seed=s)`` seeds env i with ``s + i`` (a list gives each env its own).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        preset: str | NavParams = "paper",
        reward: str = "sparse",
        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
        render_mode: str | None = None,
        engine: str | Engine = "numpy",
        device: str = "cpu",
        **overrides: Any,
    ):
        self.params = make_params(preset, **overrides)
        self.engine = engine if isinstance(engine, Engine) else resolve_engine(engine, device)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'rgb_array'")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"unknown autoreset_mode {autoreset_mode!r}; valid: {[m.value for m in AutoresetMode]}"
            ) from None
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.render_mode = render_mode
        self.batch = NavBatch(
            self.params, reward, num_envs, track_trails=render_mode is not None, engine=self.engine
        )
        self.num_envs = self.batch.num_envs
        self.single_observation_space = observation_space(self.params)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset envs: all of them, or those in ``options["reset_mask"]``.

        ``options["scenarios"]`` (a list of :class:`Scenario`, one per reset env) places the
        tasks instead of drawing them.
        """
        options = dict(options or {})
        unknown = sorted(set(options) - {"scenarios", "reset_mask"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid: ['reset_mask', 'scenarios']")
        if seed is not None:
            seeds = (
                [seed + i for i in range(self.num_envs)]
                if isinstance(seed, (int, np.integer))
                else list(seed)
            )
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} envs")
            self.batch.seed(seeds)
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = to_numpy(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != bool:
                raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},)")
            if not self._started and not mask.all():
                raise ValueError("the first reset must reset every env (reset_mask all True)")
        indices = np.flatnonzero(mask)
        scenarios = options.get("scenarios")
        self.batch.reset_envs(indices, scenarios)
        self._needs_reset[indices] = False
        self._started = True
        return self.batch.observation(), self._state_info()

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; finished ones are reset as ``autoreset_mode`` says."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        act = check_actions(actions, (self.num_envs, 2), self.engine)
        if self.autoreset_mode is AutoresetMode.DISABLED and self._needs_reset.any():
            raise gym.error.ResetNeeded(
                f"envs {np.flatnonzero(self._needs_reset).tolist()} finished; reset them with "
                "options={'reset_mask': mask}"
            )
        res = self.batch.step(act)
        obs, reward, terminated, truncated, info = res
        xp, e = self.engine.xp, self.engine
        done = to_numpy(terminated | truncated)
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if done.any():
                info["final_obs"] = xp.asarray(obs, copy=True)
                info["_final_obs"] = e.asarray(done)
                idx = done.nonzero()[0]
                obs[e.asarray(idx)] = self.batch.reset_envs(idx)
        elif self.autoreset_mode is AutoresetMode.NEXT_STEP:
            prev = self._needs_reset
            if prev.any():
                idx = prev.nonzero()[0]
                rows = e.asarray(idx)
                obs[rows] = self.batch.reset_envs(idx)
                reward[rows] = 0.0
                terminated[rows] = False
                truncated[rows] = False
                for key in ("success", "crash", "lost", "time_limit"):
                    info[key][rows] = False
                for key, value in self._state_info().items():
                    info[key][rows] = value[rows]
            self._needs_reset = to_numpy(terminated | truncated)
        else:
            self._needs_reset = done
        return obs, reward, terminated, truncated, info

    def _state_info(self) -> dict[str, Any]:
        b, xp = self.batch, self.engine.xp
        return {key: xp.asarray(getattr(b, key), copy=True) for key in ("position", "heading", "speed")}

    def scenario(self, i: int) -> Scenario:
        """The task env ``i`` is running (as at its reset)."""
        return self.batch.scenario(i)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One top-down RGB frame per env (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        return tuple(render_frame(self.batch, i) for i in range(self.num_envs))
