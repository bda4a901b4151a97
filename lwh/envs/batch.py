"""State holder for N navigation envs: the thin stateful layer over :mod:`lwh.envs.core`.

Both gymnasium shells (:class:`~lwh.envs.vector_env.UavNavVectorEnv` and
:class:`~lwh.envs.single_env.UavNavEnv`) keep one :class:`NavBatch`; it steps all envs at
once and never resets by itself (autoreset is the vector shell's job).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

import lwh.envs.core as core  # the module, not through the package (whose __init__ imports this one)
from lwh.engine import NUMPY, Engine, to_numpy
from lwh.envs.params import NavParams
from lwh.envs.rewards import StepOutcome, get_reward_fn
from lwh.envs.scenario import Scenario, sample_endpoints, validate_scenario
from lwh.envs.terrain import Terrain, draw_key


class StepResult(NamedTuple):
    """One step of N envs (arrays of the batch's engine)."""

    obs: Any  # (N, obs_dim) float32
    reward: Any  # (N,) float64
    terminated: Any  # (N,) bool: success, crash or lost
    truncated: Any  # (N,) bool: the step limit, and no termination
    info: dict[str, Any]


class NavBatch:
    """Arrays of shape (N, ...) for N envs, plus one random generator per env.

    Args:
        params: simulator parameters.
        reward: reward scheme name (see :mod:`lwh.envs.rewards`).
        num_envs: N.
        track_trails: keep each env's positions since its reset (for rendering).
        engine: the array library and device the state lives on (numpy by default); the
            per-env generators that draw the tasks stay on the host, so every engine runs the
            same tasks for the same seeds.
    """

    def __init__(
        self,
        params: NavParams,
        reward: str,
        num_envs: int,
        track_trails: bool = False,
        engine: Engine = NUMPY,
    ):
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.params = params
        self.engine = engine
        self.reward_name = reward
        self.reward_fn = get_reward_fn(reward, params.scope_m)
        self.num_envs = int(num_envs)
        n = self.num_envs
        e = engine
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
        self.terrain = Terrain(n, params, engine)
        self.start = e.zeros((n, 2))
        self.goal = e.zeros((n, 2))
        self.position = e.zeros((n, 2))
        self.heading = e.zeros(n)
        self.speed = e.zeros(n)
        self.start_heading = e.zeros(n)
        self.start_speed = e.zeros(n)
        self.goal_distance = e.zeros(n)
        self.steps = e.zeros(n, dtype=e.xp.int64)
        self.readings_m = e.full((n, params.ray_angles.size), params.scope_m)
        self.tables = core.tables(params, self.position)
        # The block of cells around each env's position, shared by the readings there and
        # the next move from there.
        self.block = core.nearby_block(self.position, self.terrain, params, self.tables)
        self.ready = e.zeros(n, dtype=e.xp.bool)
        self.track_trails = track_trails
        self.trails: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]

    # ----------------------------------------------------------------- seeding / reset
    def seed(self, seeds: Sequence[int | None]) -> None:
        """Give env i a fresh generator seeded with ``seeds[i]`` (None: from OS entropy)."""
        for i, s in enumerate(seeds):
            self.rngs[i] = np.random.default_rng(s)

    def reset_envs(self, indices: np.ndarray, scenarios: Sequence[Scenario] | None = None) -> Any:
        """Start a new task in each env of ``indices``: the given scenarios, or random ones.

        Returns:
            the first observations of these envs, (n, obs_dim) float32 arrays of the engine.
        """
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        if scenarios is not None:
            if len(scenarios) != indices.size:
                raise ValueError(f"got {len(scenarios)} scenarios for {indices.size} envs; give one per env")
            for sc in scenarios:
                if not isinstance(sc, Scenario):
                    raise ValueError(f"scenarios must be lwh.envs.Scenario, got {type(sc).__name__}")
                validate_scenario(sc, self.params)
        keys = np.zeros(indices.size, dtype=np.uint64)
        rows = []  # start x, y, goal x, y, heading, speed of each reset env
        for k, i in enumerate(indices):
            if scenarios is not None:
                sc = scenarios[k]
                self.terrain.set_explicit(int(i), np.asarray(sc.heights))
                rows.append((*sc.start, *sc.goal, sc.heading, sc.speed))
            else:
                # The same draws, in the same order, as sample_task.
                rng = self.rngs[i]
                keys[k] = draw_key(rng)
                start, goal, (heading,) = sample_endpoints(rng, self.params)
                rows.append((*start, *goal, heading, 0.0))
        if scenarios is None:
            self.terrain.set_procedural(indices, keys)
        return self._load(indices, np.array(rows, dtype=np.float64).reshape(-1, 6))

    def _load(self, indices: np.ndarray, rows: np.ndarray) -> Any:
        """Place envs ``indices`` at their tasks: rows of (start x, y, goal x, y, heading, speed);
        returns their observations there."""
        heading = np.array([math.fmod(h, core.TWO_PI) % core.TWO_PI for h in rows[:, 4].tolist()])
        start, goal, speed = rows[:, 0:2], rows[:, 2:4], rows[:, 5]
        distance = np.array([math.hypot(gx - sx, gy - sy) for sx, sy, gx, gy in rows[:, :4].tolist()])
        e, p, tables = self.engine, self.params, self.tables
        idx = e.asarray(indices)
        start, goal, heading, speed = (
            e.asarray(v, dtype=e.xp.float64) for v in (start, goal, heading, speed)
        )
        for name, value in (
            ("start", start),
            ("goal", goal),
            ("position", start),
            ("heading", heading),
            ("speed", speed),
            ("start_heading", heading),
            ("start_speed", speed),
            ("goal_distance", e.asarray(distance, dtype=e.xp.float64)),
        ):
            getattr(self, name)[idx] = value
        self.steps[idx] = 0
        self.ready[idx] = True
        if self.track_trails:
            for i, (x, y, v) in zip(indices, rows[:, [0, 1, 5]].tolist(), strict=True):
                self.trails[int(i)] = [(x, y, v)]
        # The readings at the start, and the block the first move starts from.
        block = core.nearby_block(start, self.terrain, p, tables, env=idx)
        for mine, new in zip(self.block, block, strict=True):
            mine[idx] = new
        direction = core.heading_vector(heading)
        readings_m = core.range_readings(direction, block, p, tables)
        self.readings_m[idx] = readings_m
        offset, dist = core.goal_offset(start, goal)
        return core.observe(readings_m, offset, dist, direction, speed, p, tables)

    def scenario(self, i: int) -> Scenario:
        """The task env ``i`` is running, as it was at its reset."""
        return Scenario(
            heights=self.terrain.heights(i),
            start=(float(self.start[i, 0]), float(self.start[i, 1])),
            goal=(float(self.goal[i, 0]), float(self.goal[i, 1])),
            heading=float(self.start_heading[i]),
            speed=float(self.start_speed[i]),
        )

    # ---------------------------------------------------------------- checkpointing
    _ARRAYS = (
        "start",
        "goal",
        "position",
        "heading",
        "speed",
        "start_heading",
        "start_speed",
        "goal_distance",
        "steps",
        "readings_m",
        "ready",
    )

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: arrays, task keys, generator states.

        Envs running placed scenarios are not supported (their grids are not saved).
        """
        if self.terrain.explicit.any():
            raise ValueError("cannot checkpoint envs that run placed scenarios")
        state = {k: to_numpy(getattr(self, k)).copy() for k in self._ARRAYS}
        state["terrain_key"] = self.terrain.key.copy()
        state["rngs"] = [rng.bit_generator.state for rng in self.rngs]
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(f"checkpoint holds {len(state['rngs'])} envs, this batch has {self.num_envs}")
        for k in self._ARRAYS:
            setattr(self, k, self.engine.asarray(np.array(state[k])))
        self.terrain.load_keys(state["terrain_key"])
        for rng, rs in zip(self.rngs, state["rngs"], strict=True):
            rng.bit_generator.state = rs
        self.block = core.nearby_block(self.position, self.terrain, self.params, self.tables)

    # ------------------------------------------------------------------------ step
    def observation(self, indices: Any = slice(None)) -> Any:
        """Current observations of ``indices``, (n, obs_dim) float32 arrays of the engine."""
        if not isinstance(indices, slice):
            indices = self.engine.asarray(indices)
        offset, dist = core.goal_offset(self.position[indices], self.goal[indices])
        direction = core.heading_vector(self.heading[indices])
        return core.observe(
            self.readings_m[indices], offset, dist, direction, self.speed[indices], self.params, self.tables
        )

    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every env by one step (the caller checks ``actions``)."""
        p, tables = self.params, self.tables
        xp = self.engine.xp
        act = xp.minimum(xp.maximum(actions, -1.0), 1.0)  # np.clip costs ~20 us a call
        mv = core.move(self.position, self.heading, self.speed, act, self.block, p)
        self.block = core.nearby_block(mv.position, self.terrain, p, tables)
        readings_m = core.range_readings(mv.direction, self.block, p, tables)
        offset, dist = core.goal_offset(mv.position, self.goal)

        # Success wins over a crash on the same step (released code), both over lost.
        success = dist <= p.goal_radius_m
        ended = success | mv.crashed
        crash = ended ^ success  # crashed and not success
        terminated = ended | (dist >= p.lost_distance_m)
        lost = terminated ^ ended  # far and neither of the others
        self.steps = self.steps + 1
        truncated = (self.steps >= p.max_steps) & ~terminated

        outcome = StepOutcome(success, crash, self.goal_distance - dist, readings_m, act)
        reward = self.reward_fn(outcome)

        self.position, self.heading, self.speed = mv.position, mv.heading, mv.speed
        self.goal_distance, self.readings_m = dist, readings_m
        if self.track_trails:
            position, speed = to_numpy(mv.position), to_numpy(mv.speed)
            for i in range(self.num_envs):
                self.trails[i].append((float(position[i, 0]), float(position[i, 1]), float(speed[i])))
        info: dict[str, Any] = {
            "position": xp.asarray(mv.position, copy=True),
            "heading": xp.asarray(mv.heading, copy=True),
            "speed": xp.asarray(mv.speed, copy=True),
            "success": success,
            "crash": crash,
            "lost": lost,
            "time_limit": truncated,
        }
        obs = core.observe(readings_m, offset, dist, mv.direction, mv.speed, p, tables)
        return StepResult(obs, reward, terminated, truncated, info)
