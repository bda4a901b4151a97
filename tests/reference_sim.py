"""A scalar, loop-based re-implementation of SPEC section 1, written apart from lwh.envs.core.

It checks every obstacle cell within a 5 x 5 neighbourhood (no block trick, no batching)
and solves each ray-circle quadratic with the textbook root ``b - sqrt(b^2 - c)``.
"""

from __future__ import annotations

import math

import numpy as np

from lwh.envs.params import NavParams


def obstacle_centres(heights: np.ndarray, x: float, y: float, p: NavParams) -> list[tuple[float, float]]:
    """Centres of obstacle cylinders in the 5 x 5 cells around (x, y)."""
    ci, cj = math.floor(x / p.period_m), math.floor(y / p.period_m)
    out = []
    for i in range(ci - 2, ci + 3):
        for j in range(cj - 2, cj + 3):
            gi, gj = i + p.pad_cells, j + p.pad_cells
            if 0 <= gi < heights.shape[0] and 0 <= gj < heights.shape[1] and heights[gi, gj] > p.altitude_m:
                out.append(((i + 0.5) * p.period_m, (j + 0.5) * p.period_m))
    return out


def ray_hit(x: float, y: float, angle: float, cx: float, cy: float, r: float) -> float:
    """Distance along the ray to the circle, inf if it misses (origin outside)."""
    ux, uy = math.sin(angle), math.cos(angle)
    b = (cx - x) * ux + (cy - y) * uy
    c = (cx - x) ** 2 + (cy - y) ** 2 - r * r
    disc = b * b - c
    if disc < 0 or b <= 0:
        return math.inf
    return b - math.sqrt(disc)


def readings(heights: np.ndarray, x: float, y: float, heading: float, p: NavParams) -> list[float]:
    """Normalised range readings in observation order (basic then extra)."""
    out = []
    centres = obstacle_centres(heights, x, y, p)
    for a in p.basic_ray_angles + p.extra_ray_angles:
        best = min((ray_hit(x, y, heading + a, cx, cy, p.radius_m) for cx, cy in centres), default=math.inf)
        out.append(min(best, p.scope_m) / p.scope_m)
    return out


def observation(heights, x, y, heading, speed, goal, p: NavParams) -> np.ndarray:
    """The 22-float observation."""
    rays = readings(heights, x, y, heading, p)
    dx, dy = goal[0] - x, goal[1] - y
    d = math.hypot(dx, dy)
    xi = math.atan2(dx, dy)
    mid = [
        2 * (d / (math.sqrt(2) * p.period_m * p.num_cells) - 0.5),
        math.sin(xi),
        math.cos(xi),
        math.sin(heading),
        math.cos(heading),
        2 * (speed / p.max_speed_mps - 0.5),
    ]
    nb = len(p.basic_ray_angles)
    return np.array(rays[:nb] + mid + rays[nb:])


def step(heights, x, y, heading, speed, goal, action, p: NavParams):
    """One step; returns (x, y, heading, speed, outcome) with outcome in
    {None, 'success', 'crash', 'lost'}."""
    steer = min(max(action[0], -1.0), 1.0)
    thr = min(max(action[1], -1.0), 1.0)
    heading = (heading + 0.25 * math.pi * steer) % (2 * math.pi)
    if thr >= 0:
        speed = speed + 2 * thr * (-math.tanh(0.5 * (speed - p.max_speed_mps)))
    else:
        speed = speed + 2 * thr * math.tanh(0.5 * speed)
    keep = p.radius_m + p.clearance_m
    travel, crashed = speed, False
    for cx, cy in obstacle_centres(heights, x, y, p):
        t = ray_hit(x, y, heading, cx, cy, keep)
        if t <= travel:
            travel, crashed = t, True
    x, y = x + travel * math.sin(heading), y + travel * math.cos(heading)
    d = math.hypot(goal[0] - x, goal[1] - y)
    if d <= p.goal_radius_m:
        return x, y, heading, speed, "success"
    if crashed:
        return x, y, heading, speed, "crash"
    if d >= p.lost_distance_m:
        return x, y, heading, speed, "lost"
    return x, y, heading, speed, None
