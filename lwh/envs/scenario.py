"""Navigation tasks: the :class:`Scenario` a user can place, and random task sampling."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lwh.envs.params import NavParams
from lwh.envs.terrain import draw_key, procedural_heights


@dataclass(frozen=True)
class Scenario:
    """One navigation task.

    Attributes:
        heights: building heights in metres, shape ``(G, G)`` with
            ``G = num_cells + 2 * pad_cells``; index ``[i + pad_cells, j + pad_cells]`` holds
            cell i (east) j (north), centred at ``((i + 0.5) * period, (j + 0.5) * period)``.
        start: (x, y) start position in metres.
        goal: (x, y) goal position in metres.
        heading: initial heading in radians, clockwise from north.
        speed: initial speed in m/s.
    """

    heights: np.ndarray
    start: tuple[float, float]
    goal: tuple[float, float]
    heading: float
    speed: float = 0.0


def _nearest_obstacle_gap(heights: np.ndarray, point: np.ndarray, params: NavParams) -> float:
    """Distance from ``point`` to the nearest obstacle axis, +inf when none is near."""
    period, pad = params.period_m, params.pad_cells
    base = np.floor(point / period - 0.5).astype(int)
    best = math.inf
    for di in range(-1, 3):
        for dj in range(-1, 3):
            i, j = base[0] + di, base[1] + dj
            gi, gj = i + pad, j + pad
            inside = 0 <= gi < heights.shape[0] and 0 <= gj < heights.shape[1]
            if inside and heights[gi, gj] > params.altitude_m:
                centre = (np.array([i, j]) + 0.5) * period
                best = min(best, float(np.hypot(*(point - centre))))
    return best


def validate_scenario(sc: Scenario, params: NavParams) -> None:
    """Check a scenario against the parameters, naming the first problem.

    Raises:
        ValueError: wrong grid shape, non-finite values, a start or goal outside the task
            area or inside an obstacle (within radius + clearance of its axis), a speed
            outside [0, max_speed].
    """
    heights = np.asarray(sc.heights)
    size = params.grid_size
    if heights.shape != (size, size):
        raise ValueError(
            f"scenario heights must have shape ({size}, {size}) = num_cells + 2*pad_cells "
            f"per side, got {heights.shape}"
        )
    if not np.all(np.isfinite(heights)):
        raise ValueError("scenario heights contain NaN or infinite values")
    side = params.period_m * params.num_cells
    keep_out = params.radius_m + params.clearance_m
    for name in ("start", "goal"):
        point = np.asarray(getattr(sc, name), dtype=np.float64)
        shown = tuple(float(v) for v in point.reshape(-1))
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"scenario {name} must be two finite numbers, got {getattr(sc, name)!r}")
        if np.any(point < 0.0) or np.any(point > side):
            raise ValueError(f"scenario {name} {shown} lies outside the task area [0, {side}] m per axis")
        gap = _nearest_obstacle_gap(heights, point, params)
        if gap <= keep_out:
            raise ValueError(
                f"scenario {name} {shown} lies inside an obstacle: {gap:.3f} m from its "
                f"axis, at most radius + clearance = {keep_out} m"
            )
    if not math.isfinite(sc.heading):
        raise ValueError(f"scenario heading must be finite, got {sc.heading!r}")
    if not (math.isfinite(sc.speed) and 0.0 <= sc.speed <= params.max_speed_mps):
        raise ValueError(f"scenario speed must lie in [0, {params.max_speed_mps}] m/s, got {sc.speed!r}")


def _sample_point(rng: np.random.Generator, params: NavParams) -> tuple[float, float]:
    """A uniform point of a random task cell, farther than radius + clearance from its centre."""
    keep_out = params.radius_m + params.clearance_m
    period = params.period_m
    ci, cj = rng.integers(0, params.num_cells, size=2).tolist()
    while True:
        fx, fy = rng.random(), rng.random()
        if math.hypot(fx - 0.5, fy - 0.5) * period > keep_out:
            return (ci + fx) * period, (cj + fy) * period


def sample_endpoints(rng: np.random.Generator, params: NavParams) -> tuple[tuple[float, float], ...]:
    """A start, a goal at least ``min_start_goal_m`` away, and the initial heading."""
    start = _sample_point(rng, params)
    while True:
        goal = _sample_point(rng, params)
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) >= params.min_start_goal_m:
            break
    return start, goal, (float(rng.uniform(0.0, 2.0 * np.pi)),)


def sample_task(rng: np.random.Generator, params: NavParams) -> Scenario:
    """A random task: heights, a start, a goal at least ``min_start_goal_m`` away, a heading.

    The initial heading is uniform on [0, 2 pi) and the speed 0 (see docs/deviations.md).
    """
    heights = procedural_heights(draw_key(rng), params)
    start, goal, (heading,) = sample_endpoints(rng, params)
    return Scenario(heights, start, goal, heading)
