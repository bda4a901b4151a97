"""The batched core of the navigation simulator (SPEC section 1), on any array engine.

Every function takes arrays whose first axis is the env axis ``N`` and frozen
:class:`~lwh.envs.params.NavParams`; none loops over envs in Python. The functions are
written against the array API standard: their namespace comes from their inputs, so the
same lines run on numpy arrays and on torch tensors on any device (:mod:`lwh.engine`). The
gymnasium shells in :mod:`lwh.envs.vector_env` and :mod:`lwh.envs.single_env` hold the
state (:class:`~lwh.envs.batch.NavBatch`) and call these.

Frame: x east, y north; headings and bearings clockwise from north, so a heading ``phi``
points along ``(sin phi, cos phi)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from lwh.engine import device_of, namespace
from lwh.envs.params import NavParams
from lwh.envs.terrain import Terrain

TWO_PI = 2.0 * np.pi


class Block(NamedTuple):
    """The cells whose buildings can matter around each env's position.

    Attributes:
        x, y: cell centres in metres (east, north), shape (N, K) each.
        obstacle: whether that cell holds an obstacle, shape (N, K) bool.
    """

    x: Any
    y: Any
    obstacle: Any


class Move(NamedTuple):
    """Result of one dynamics step, all shape (N,) or (N, 2)."""

    position: Any
    heading: Any
    speed: Any
    crashed: Any


class RayTable(NamedTuple):
    """cos and sin of the range finders' angles, (R,) arrays of the engine."""

    cos: Any
    sin: Any


def ray_table(params: NavParams, like: Any) -> RayTable:
    """The angles' cos and sin as arrays of ``like``'s engine and device."""
    xp = namespace(like)
    angles = xp.asarray(params.ray_angles, device=device_of(like))
    return RayTable(xp.cos(angles), xp.sin(angles))


def nearby_block(position: Any, terrain: Terrain, params: NavParams, env: Any = None) -> Block:
    """Gather the (2m x 2m) block of cells around ``position`` (see ``NavParams.block_half``).

    Args:
        position: (n, 2) metres.
        terrain: the building heights of the envs.
        env: (n,) int64 which env of ``terrain`` each row is; all of them, in order, by default.
    """
    xp = namespace(position)
    device = device_of(position)
    n_envs = position.shape[0]
    half = params.block_half
    period = params.period_m
    size = params.grid_size
    width = 2 * half
    # Index of the cell centre at or south-west of the point, then the block around it.
    base = xp.astype(xp.floor(position * (1.0 / period) - 0.5), xp.int64)  # (N, 2)
    cells = base[:, :, None] + xp.arange(1 - half, half + 1, dtype=xp.int64, device=device)  # (N, 2, 2m)
    grid = cells + params.pad_cells
    inside_axis = (grid >= 0) & (grid < size)
    grid = xp.minimum(xp.maximum(grid, 0), size - 1)
    gi, gj = grid[:, 0, :, None], grid[:, 1, None, :]  # (N, 2m, 1), (N, 1, 2m)
    if env is None:
        env = xp.arange(n_envs, dtype=xp.int64, device=device)
    obstacle = terrain.obstacle(env[:, None, None], gi, gj)
    obstacle = obstacle & inside_axis[:, 0, :, None] & inside_axis[:, 1, None, :]
    axis = (xp.astype(cells, xp.float64) + 0.5) * period  # (N, 2, 2m)
    ones = xp.ones((1, 1, width), dtype=xp.float64, device=device)  # exact: broadcasts the axes
    k = width * width
    return Block(
        x=xp.reshape(axis[:, 0, :, None] * ones, (n_envs, k)),
        y=xp.reshape(axis[:, 1, None, :] * xp.reshape(ones, (1, width, 1)), (n_envs, k)),
        obstacle=xp.reshape(obstacle, (n_envs, k)),
    )


def _first_hit(bx: Any, c2: Any, limit: Any) -> Any:
    """Smallest t in [0, limit] where a ray meets a circle, +inf if none.

    With the ray origin p, unit direction u, circle centre c and radius r:
    ``bx = (c - p) . u`` and ``c2 = |c - p|^2 - r^2``; the ray meets the circle at
    ``t = bx - sqrt(bx^2 - c2) = c2 / (bx + sqrt(bx^2 - c2))`` (the second form keeps
    precision when t is small). An origin already inside (c2 <= 0) hits at t = 0.
    """
    xp = namespace(bx)
    disc = bx * bx - c2
    root = xp.sqrt(xp.clip(disc, min=0.0))
    denom = bx + root
    ahead = denom > 0.0
    t = xp.where(ahead, c2 / xp.where(ahead, denom, 1.0), xp.inf)
    inside = c2 <= 0.0
    t = xp.where(inside, 0.0, t)
    hit = inside | ((disc >= 0.0) & (bx > 0.0) & (t <= limit))
    return xp.where(hit, t, xp.inf)


def _ray_hits(
    wx: Any, wy: Any, dist2: Any, sin_h: Any, cos_h: Any, near: Any, params: NavParams, rays: RayTable
) -> Any:
    """Distance along each ray to the circle of each (env, cell) row, ``scope_m`` on a miss.

    The rows broadcast (any shape ``S``); ``near`` (S, or None for all) marks the rows that
    hold an obstacle within reach. Returns (S..., R).
    """
    xp = namespace(wx)
    scope = params.scope_m
    # (c - p) . u for u at heading + a: cos(a) * along + sin(a) * across.
    along = wx * sin_h + wy * cos_h
    across = wx * cos_h - wy * sin_h
    bx = along[..., None] * rays.cos + across[..., None] * rays.sin  # (S..., R)
    c2 = (dist2 - params.radius_m**2)[..., None]  # > 0 where near: never inside
    # First hit t = c2 / (bx + sqrt(bx^2 - c2)) where the ray meets the circle ahead.
    disc = bx * bx - c2
    hit = (disc >= 0.0) & (bx > 0.0)
    if near is not None:
        hit = hit & near[..., None]
    denom = xp.sqrt(xp.clip(disc, min=0.0)) + bx
    return xp.where(hit, c2 / xp.where(hit, denom, 1.0), scope)


def range_readings(position: Any, heading: Any, block: Block, params: NavParams, rays: RayTable) -> Any:
    """Distance (metres) to the first obstacle surface along each range finder.

    Exact ray-circle intersection against obstacle cylinders of ``radius_m``; a ray that
    meets nothing within ``scope_m`` reads ``scope_m``. Only (env, cell) pairs holding an
    obstacle within reach (centre closer than ``scope + radius``) can hit.

    The arithmetic of a pair is one function (``_ray_hits``) on every engine; how the pairs
    are laid out is the engine's: numpy gathers the pairs within reach and reduces each
    env's group (the least work on a CPU), other engines compute every (env, cell, ray)
    triple of the block with fixed shapes (what a GPU and a captured graph want). Both give
    the same readings.

    Returns:
        (N, R) distances in [0, scope_m], rays in observation order.
    """
    xp = namespace(position)
    scope = params.scope_m
    wx = block.x - position[:, 0:1]  # (N, K)
    wy = block.y - position[:, 1:2]
    dist2 = wx * wx + wy * wy
    reach = scope + params.radius_m
    near = block.obstacle & (dist2 < reach * reach)
    if xp is not np:
        sin_h, cos_h = xp.sin(heading)[:, None], xp.cos(heading)[:, None]
        t = _ray_hits(wx, wy, dist2, sin_h, cos_h, near, params, rays)  # (N, K, R)
        return xp.clip(xp.min(t, axis=1), max=scope)
    readings = np.full((position.shape[0], rays.cos.size), scope)
    env_idx, cell_idx = np.nonzero(near)  # sorted by env
    if env_idx.size == 0:
        return readings
    sin_h, cos_h = np.sin(heading[env_idx]), np.cos(heading[env_idx])
    pair = (env_idx, cell_idx)
    t = _ray_hits(wx[pair], wy[pair], dist2[pair], sin_h, cos_h, None, params, rays)  # (M, R)
    np.minimum(t, scope, out=t)
    # Pairs are grouped by env: reduce each group to its nearest hit.
    boundary = np.empty(env_idx.size, dtype=bool)
    boundary[0] = True
    np.not_equal(env_idx[1:], env_idx[:-1], out=boundary[1:])
    first = np.flatnonzero(boundary)
    readings[env_idx[first]] = np.minimum.reduceat(t, first, axis=0)
    return readings


def apply_action(heading: Any, speed: Any, action: Any, params: NavParams) -> tuple[Any, Any]:
    """New heading and speed from a clipped action (steer, throttle), SPEC section 1.

    The throttle update is the released code's soft-saturating form of eq. 7's ``v + rho``:
    it keeps the speed inside [0, max_speed] without clipping.
    """
    xp = namespace(heading)
    steer, throttle = action[:, 0], action[:, 1]
    new_heading = xp.remainder(heading + 0.25 * np.pi * steer, TWO_PI)
    gain = xp.where(
        throttle >= 0.0,
        -xp.tanh(0.5 * (speed - params.max_speed_mps)),
        xp.tanh(0.5 * speed),
    )
    new_speed = speed + 2.0 * throttle * gain
    return new_heading, new_speed


def move(position: Any, heading: Any, speed: Any, action: Any, block: Block, params: NavParams) -> Move:
    """One 1-second step: turn, change speed, fly straight, stop at the first collision.

    ``block`` is gathered at the start ``position``. The UAV crashes when its straight
    segment comes within ``radius_m + clearance_m`` of an obstacle's axis; it then stops at
    that point.
    """
    xp = namespace(position)
    new_heading, new_speed = apply_action(heading, speed, action, params)
    ux, uy = xp.sin(new_heading), xp.cos(new_heading)
    wx = block.x - position[:, 0:1]
    wy = block.y - position[:, 1:2]
    keep_out = params.radius_m + params.clearance_m
    c2 = xp.where(block.obstacle, wx * wx + wy * wy - keep_out**2, xp.inf)
    bx = ux[:, None] * wx + uy[:, None] * wy
    t_hit = xp.min(_first_hit(bx, c2, new_speed[:, None]), axis=1)
    crashed = xp.isfinite(t_hit)
    travel = xp.where(crashed, t_hit, new_speed)
    new_position = xp.stack((travel * ux, travel * uy), axis=1) + position
    return Move(new_position, new_heading, new_speed, crashed)


def goal_offset(position: Any, goal: Any) -> tuple[Any, Any]:
    """Vector to the goal (N, 2) and its length (N,)."""
    xp = namespace(position)
    offset = goal - position
    return offset, xp.hypot(offset[:, 0], offset[:, 1])


def observe(readings_m: Any, position: Any, goal: Any, heading: Any, speed: Any, params: NavParams) -> Any:
    """The observation vector, layout of the released code (SPEC section 1 table).

    Returns:
        (N, obs_dim) float32: basic rays, goal distance, sin/cos goal bearing, sin/cos
        heading, speed, extra rays.
    """
    xp = namespace(position)
    n_basic = params.num_basic_rays
    offset, dist = goal_offset(position, goal)
    scale = 1.0 / params.scope_m
    # Bearing clockwise from north: sin = east offset / d, cos = north offset / d; north at the goal.
    at_goal = dist == 0.0
    unit = offset / xp.where(at_goal, 1.0, dist)[:, None]
    unit = xp.stack((xp.where(at_goal, 0.0, unit[:, 0]), xp.where(at_goal, 1.0, unit[:, 1])), axis=1)
    middle = xp.stack(
        (
            2.0 * (dist / params.distance_scale_m - 0.5),
            unit[:, 0],
            unit[:, 1],
            xp.sin(heading),
            xp.cos(heading),
            speed * (2.0 / params.max_speed_mps) - 1.0,
        ),
        axis=1,
    )
    obs = xp.concat((readings_m[:, :n_basic] * scale, middle, readings_m[:, n_basic:] * scale), axis=1)
    return xp.astype(obs, xp.float32)
