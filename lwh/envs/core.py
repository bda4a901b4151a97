"""The batched, pure numpy core of the navigation simulator (SPEC section 1).

Every function takes arrays whose first axis is the env axis ``N`` and frozen
:class:`~lwh.envs.params.NavParams`; none loops over envs in Python. The gymnasium shells in
:mod:`lwh.envs.vector_env` and :mod:`lwh.envs.single_env` hold the state and call these.

Frame: x east, y north; headings and bearings clockwise from north, so a heading ``phi``
points along ``(sin phi, cos phi)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lwh.envs.params import NavParams
from lwh.envs.terrain import Terrain

TWO_PI = 2.0 * np.pi


class Block(NamedTuple):
    """The cells whose buildings can matter around each env's position.

    Attributes:
        center: cell centres in metres, shape (N, K, 2).
        obstacle: whether that cell holds an obstacle, shape (N, K) bool.
    """

    center: np.ndarray
    obstacle: np.ndarray


class Move(NamedTuple):
    """Result of one dynamics step, all shape (N,) or (N, 2)."""

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    crashed: np.ndarray


def nearby_block(
    position: np.ndarray, terrain: Terrain, params: NavParams, env: np.ndarray | None = None
) -> Block:
    """Gather the (2m x 2m) block of cells around ``position`` (see ``NavParams.block_half``).

    Args:
        position: (n, 2) metres.
        terrain: the building heights of the envs.
        env: (n,) which env of ``terrain`` each row is; all of them, in order, by default.
    """
    n_envs = position.shape[0]
    half = params.block_half
    period = params.period_m
    size = params.grid_size
    width = 2 * half
    # Index of the cell centre at or south-west of the point, then the block around it.
    base = np.floor(position * (1.0 / period) - 0.5).astype(np.int64)  # (N, 2)
    cells = base[:, :, None] + np.arange(1 - half, half + 1)  # (N, 2, 2m): east, north
    grid = cells + params.pad_cells
    inside_axis = (grid >= 0) & (grid < size)
    np.minimum(np.maximum(grid, 0, out=grid), size - 1, out=grid)
    gi, gj = grid[:, 0, :, None], grid[:, 1, None, :]  # (N, 2m, 1), (N, 1, 2m)
    env = (np.arange(n_envs) if env is None else np.asarray(env))[:, None, None]
    obstacle = terrain.obstacle(env, gi, gj)
    obstacle &= inside_axis[:, 0, :, None] & inside_axis[:, 1, None, :]
    axis = (cells + 0.5) * period  # (N, 2, 2m)
    center = np.empty((n_envs, width, width, 2))
    center[..., 0] = axis[:, 0, :, None]
    center[..., 1] = axis[:, 1, None, :]
    return Block(
        center=center.reshape(n_envs, width * width, 2),
        obstacle=obstacle.reshape(n_envs, width * width),
    )


def _first_hit(bx: np.ndarray, c2: np.ndarray, limit: float | np.ndarray) -> np.ndarray:
    """Smallest t in [0, limit] where a ray meets a circle, +inf if none.

    With the ray origin p, unit direction u, circle centre c and radius r:
    ``bx = (c - p) . u`` and ``c2 = |c - p|^2 - r^2``; the ray meets the circle at
    ``t = bx - sqrt(bx^2 - c2) = c2 / (bx + sqrt(bx^2 - c2))`` (the second form keeps
    precision when t is small). An origin already inside (c2 <= 0) hits at t = 0.
    """
    disc = bx * bx - c2
    root = np.sqrt(np.maximum(disc, 0.0))
    denom = bx + root
    t = np.divide(c2, denom, out=np.full(np.broadcast(c2, denom).shape, np.inf), where=denom > 0.0)
    inside = c2 <= 0.0
    t = np.where(inside, 0.0, t)
    hit = inside | ((disc >= 0.0) & (bx > 0.0) & (t <= limit))
    return np.where(hit, t, np.inf)


def range_readings(position: np.ndarray, heading: np.ndarray, block: Block, params: NavParams) -> np.ndarray:
    """Distance (metres) to the first obstacle surface along each range finder.

    Exact ray-circle intersection against obstacle cylinders of ``radius_m``; a ray that
    meets nothing within ``scope_m`` reads ``scope_m``. Only (env, obstacle) pairs within
    reach (centre closer than ``scope + radius``) are computed.

    Returns:
        (N, R) distances in [0, scope_m], rays in observation order.
    """
    n_envs = position.shape[0]
    angles = params.ray_angles
    readings = np.full((n_envs, angles.size), params.scope_m)
    wx = block.center[:, :, 0] - position[:, 0:1]  # (N, K)
    wy = block.center[:, :, 1] - position[:, 1:2]
    dist2 = wx * wx + wy * wy
    reach = params.scope_m + params.radius_m
    env_idx, cell_idx = np.nonzero(block.obstacle & (dist2 < reach * reach))  # sorted by env
    if env_idx.size == 0:
        return readings
    wx, wy = wx[env_idx, cell_idx], wy[env_idx, cell_idx]
    sin_h, cos_h = np.sin(heading[env_idx]), np.cos(heading[env_idx])
    # (c - p) . u for u at heading + a: cos(a) * along + sin(a) * across.
    along = wx * sin_h + wy * cos_h
    across = wx * cos_h - wy * sin_h
    bx = along[:, None] * np.cos(angles)  # (M, R)
    bx += across[:, None] * np.sin(angles)
    c2 = (dist2[env_idx, cell_idx] - params.radius_m**2)[:, None]  # > 0: never inside
    # First hit t = c2 / (bx + sqrt(bx^2 - c2)) where the ray meets the circle ahead.
    disc = bx * bx
    disc -= c2
    hit = disc >= 0.0
    hit &= bx > 0.0
    np.maximum(disc, 0.0, out=disc)
    np.sqrt(disc, out=disc)
    disc += bx
    t = np.divide(c2, disc, out=np.full(disc.shape, params.scope_m), where=hit)
    np.minimum(t, params.scope_m, out=t)
    # Pairs are grouped by env: reduce each group to its nearest hit.
    boundary = np.empty(env_idx.size, dtype=bool)
    boundary[0] = True
    np.not_equal(env_idx[1:], env_idx[:-1], out=boundary[1:])
    first = np.flatnonzero(boundary)
    readings[env_idx[first]] = np.minimum.reduceat(t, first, axis=0)
    return readings


def apply_action(
    heading: np.ndarray, speed: np.ndarray, action: np.ndarray, params: NavParams
) -> tuple[np.ndarray, np.ndarray]:
    """New heading and speed from a clipped action (steer, throttle), SPEC section 1.

    The throttle update is the released code's soft-saturating form of eq. 7's ``v + rho``:
    it keeps the speed inside [0, max_speed] without clipping.
    """
    steer, throttle = action[:, 0], action[:, 1]
    new_heading = np.mod(heading + 0.25 * np.pi * steer, TWO_PI)
    gain = np.where(
        throttle >= 0.0,
        -np.tanh(0.5 * (speed - params.max_speed_mps)),
        np.tanh(0.5 * speed),
    )
    new_speed = speed + 2.0 * throttle * gain
    return new_heading, new_speed


def move(
    position: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    action: np.ndarray,
    block: Block,
    params: NavParams,
) -> Move:
    """One 1-second step: turn, change speed, fly straight, stop at the first collision.

    ``block`` is gathered at the start ``position``. The UAV crashes when its straight
    segment comes within ``radius_m + clearance_m`` of an obstacle's axis; it then stops at
    that point.
    """
    new_heading, new_speed = apply_action(heading, speed, action, params)
    ux, uy = np.sin(new_heading), np.cos(new_heading)
    wx = block.center[:, :, 0] - position[:, 0:1]
    wy = block.center[:, :, 1] - position[:, 1:2]
    keep_out = params.radius_m + params.clearance_m
    c2 = np.where(block.obstacle, wx * wx + wy * wy - keep_out**2, np.inf)
    bx = ux[:, None] * wx + uy[:, None] * wy
    t_hit = _first_hit(bx, c2, new_speed[:, None]).min(axis=1)
    crashed = np.isfinite(t_hit)
    travel = np.where(crashed, t_hit, new_speed)
    new_position = np.empty_like(position)
    np.multiply(travel, ux, out=new_position[:, 0])
    np.multiply(travel, uy, out=new_position[:, 1])
    new_position += position
    return Move(new_position, new_heading, new_speed, crashed)


def goal_offset(position: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vector to the goal (N, 2) and its length (N,)."""
    offset = goal - position
    return offset, np.hypot(offset[:, 0], offset[:, 1])


def observe(
    readings_m: np.ndarray,
    position: np.ndarray,
    goal: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    params: NavParams,
) -> np.ndarray:
    """The observation vector, layout of the released code (SPEC section 1 table).

    Returns:
        (N, obs_dim) float32: basic rays, goal distance, sin/cos goal bearing, sin/cos
        heading, speed, extra rays.
    """
    n_basic = params.num_basic_rays
    offset, dist = goal_offset(position, goal)
    obs = np.empty((position.shape[0], params.obs_dim), dtype=np.float32)
    scale = 1.0 / params.scope_m
    np.multiply(readings_m[:, :n_basic], scale, out=obs[:, :n_basic], casting="same_kind")
    np.multiply(readings_m[:, n_basic:], scale, out=obs[:, n_basic + 6 :], casting="same_kind")
    obs[:, n_basic] = 2.0 * (dist / params.distance_scale_m - 0.5)
    # Bearing clockwise from north: sin = east offset / d, cos = north offset / d.
    at_goal = dist == 0.0
    unit = offset / np.where(at_goal, 1.0, dist)[:, None]
    unit[at_goal] = (0.0, 1.0)
    obs[:, n_basic + 1 : n_basic + 3] = unit
    obs[:, n_basic + 3] = np.sin(heading)
    obs[:, n_basic + 4] = np.cos(heading)
    obs[:, n_basic + 5] = speed * (2.0 / params.max_speed_mps) - 1.0
    return obs
