"""The batched core of the navigation simulator (SPEC section 1), on any array engine.

Every function takes arrays whose first axis is the env axis ``N`` and frozen
:class:`~lwh.envs.params.NavParams`; none loops over envs in Python. The functions are
written against the array API standard: their namespace comes from their inputs, so the
same lines run on numpy arrays and on torch tensors on any device (:mod:`lwh.engine`). The
gymnasium shells in :mod:`lwh.envs.vector_env` and :mod:`lwh.envs.single_env` hold the
state (:class:`~lwh.envs.batch.NavBatch`) and call these.

At the batch sizes training uses (16 to a few hundred envs) a step costs what its array
calls cost, not their arithmetic, so each quantity is computed once a step and handed on:
the heading's sine and cosine (flight direction, range finders, observation), the cells
around the position as offsets from it (the readings there and the next move from there),
the goal distance (termination and observation).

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

#: numpy computes the range finders of at most this many (env, cell) pairs at once, so
#: that its (pairs, rays) temporaries stay in the processor's cache.
PAIRS_PER_CHUNK = 512


class Tables(NamedTuple):
    """A batch's constants, as arrays of its engine and device (:func:`tables`)."""

    ray_cos: Any  # (R,) cos of the range finders' angles, observation order
    ray_sin: Any  # (R,)
    cell_offsets: Any  # (w,) float64: the block's cells from the cell at or south-west of the point
    north: Any  # (1, 2) float64: the (sin, cos) bearing reported at the goal


class Block(NamedTuple):
    """The (w x w) cells whose buildings can matter around each env's position
    (``w = 2 * NavParams.block_half``), seen from that position.

    Attributes:
        dx: east offset (m) from the position to the centres of the block's columns, (N, w).
        dy: north offset (m) to the centres of its rows, (N, w).
        dist2: squared distance to the centre of cell (i, j), ``dx[i]**2 + dy[j]**2``, (N, w, w).
        obstacle: whether cell (i, j) holds an obstacle, (N, w, w) bool.
    """

    dx: Any
    dy: Any
    dist2: Any
    obstacle: Any


class Move(NamedTuple):
    """Result of one dynamics step, all shape (N,) or (N, 2)."""

    position: Any
    heading: Any
    speed: Any
    crashed: Any
    direction: Any  # (N, 2): sin, cos of the new heading (the unit vector flown along)


def tables(params: NavParams, like: Any) -> Tables:
    """The constants of ``params`` as arrays of ``like``'s engine and device."""
    xp = namespace(like)
    device = device_of(like)
    angles = xp.asarray(params.ray_angles, device=device)
    half = params.block_half
    offsets = xp.arange(1 - half, half + 1, dtype=xp.float64, device=device)
    north = xp.asarray([[0.0, 1.0]], dtype=xp.float64, device=device)
    return Tables(xp.cos(angles), xp.sin(angles), offsets, north)


def heading_vector(heading: Any) -> Any:
    """(sin, cos) of ``heading`` (N,): the unit vector it points along, (N, 2)."""
    xp = namespace(heading)
    return xp.concat((xp.sin(heading)[:, None], xp.cos(heading)[:, None]), axis=1)


def nearby_block(
    position: Any, terrain: Terrain, params: NavParams, consts: Tables, env: Any = None
) -> Block:
    """Gather the (2m x 2m) block of cells around ``position`` (see ``NavParams.block_half``).

    Args:
        position: (n, 2) metres.
        terrain: the building heights of the envs.
        consts: the batch's :class:`Tables`.
        env: (n,) int64 which env of ``terrain`` each row is; all of them, in order, by default.
    """
    xp = namespace(position)
    period = params.period_m
    # The cell centre at or south-west of the point, then the block around it: (N, 2, 2m)
    # cell indices (east, north), integers held as floats.
    cells = xp.floor(position * (1.0 / period) - 0.5)[:, :, None] + consts.cell_offsets
    grid = xp.astype(cells, xp.int64) + params.pad_cells
    inside = (grid >= 0) & (grid < params.grid_size)
    obstacle = terrain.obstacle(grid[:, 0, :, None], grid[:, 1, None, :], env)  # (N, 2m, 2m)
    obstacle = obstacle & inside[:, 0, :, None] & inside[:, 1, None, :]
    offset = (cells + 0.5) * period - position[:, :, None]  # (N, 2, 2m): centres minus position
    square = offset * offset
    return Block(
        dx=offset[:, 0],
        dy=offset[:, 1],
        dist2=square[:, 0, :, None] + square[:, 1, None, :],
        obstacle=obstacle,
    )


def _first_hit(bx: Any, c2: Any, limit: Any) -> Any:
    """Smallest t in [0, limit] where a ray meets a circle, +inf if none.

    With the ray origin p, unit direction u, circle centre c and radius r:
    ``bx = (c - p) . u`` and ``c2 = |c - p|^2 - r^2``; the ray meets the circle ahead where
    ``bx > 0`` and ``bx^2 >= c2``, at ``t = bx - sqrt(bx^2 - c2) = c2 / (bx + sqrt(bx^2 - c2))``
    (the second form keeps precision when t is small). An origin already inside (c2 <= 0)
    hits at t = 0.
    """
    xp = namespace(bx)
    disc = bx * bx - c2
    ahead = (disc >= 0.0) & (bx > 0.0)  # then bx + sqrt(disc) > 0
    t = c2 / xp.where(ahead, xp.sqrt(xp.maximum(disc, 0.0)) + bx, 1.0)
    return xp.where(c2 <= 0.0, 0.0, xp.where(ahead & (t <= limit), t, xp.inf))


def _ray_hits(
    wx: Any, wy: Any, dist2: Any, sin_h: Any, cos_h: Any, near: Any, params: NavParams, consts: Tables
) -> Any:
    """Distance along each ray to the circle of each (env, cell) row, ``scope_m`` on a miss.

    The rows broadcast (to any shape ``S``); ``near`` (S, or None for all) marks the rows
    that hold an obstacle within reach. Returns (S..., R).
    """
    xp = namespace(dist2)
    # (c - p) . u for u at heading + a: cos(a) * along + sin(a) * across.
    along = wx * sin_h + wy * cos_h
    across = wx * cos_h - wy * sin_h
    bx = along[..., None] * consts.ray_cos
    bx += across[..., None] * consts.ray_sin  # (S..., R)
    c2 = (dist2 - params.radius_m**2)[..., None]  # > 0 where near: never inside
    # First hit t = c2 / (bx + sqrt(bx^2 - c2)) where the ray meets the circle ahead.
    disc = bx * bx
    disc -= c2
    hit = disc >= 0.0
    hit &= bx > 0.0
    if near is not None:
        hit &= near[..., None]
    denom = xp.sqrt(xp.maximum(disc, 0.0))
    denom += bx
    return xp.where(hit, c2 / xp.where(hit, denom, 1.0), params.scope_m)


def range_readings(direction: Any, block: Block, params: NavParams, consts: Tables) -> Any:
    """Distance (metres) to the first obstacle surface along each range finder.

    Exact ray-circle intersection against obstacle cylinders of ``radius_m``; a ray that
    meets nothing within ``scope_m`` reads ``scope_m``. Only (env, cell) pairs holding an
    obstacle within reach (centre closer than ``scope + radius``) can hit.

    The arithmetic of a pair is one function (``_ray_hits``) on every engine; how the pairs
    are laid out is the engine's: numpy gathers the pairs within reach and reduces each
    env's group (the least work on a CPU; in chunks of pairs that keep the temporaries in
    cache), other engines compute every (env, cell, ray) triple of the block with fixed
    shapes (what a GPU and a captured graph want). Both give the same readings.

    Args:
        direction: (N, 2) sin, cos of each env's heading.
        block: the cells around each env's position (:func:`nearby_block`).

    Returns:
        (N, R) distances in [0, scope_m], rays in observation order.
    """
    xp = namespace(block.dist2)
    scope = params.scope_m
    reach = scope + params.radius_m
    near = block.obstacle & (block.dist2 < reach * reach)
    if xp is not np:
        sin_h, cos_h = direction[:, 0, None, None], direction[:, 1, None, None]
        t = _ray_hits(
            block.dx[:, :, None], block.dy[:, None, :], block.dist2, sin_h, cos_h, near, params, consts
        )
        return xp.minimum(xp.min(t, axis=(1, 2)), scope)  # (N, R)
    readings = np.full((block.dx.shape[0], consts.ray_cos.shape[0]), scope)
    env_idx, i_idx, j_idx = near.nonzero()  # sorted by env
    if env_idx.size == 0:
        return readings
    trig = direction[env_idx]
    wx, wy, dist2 = block.dx[env_idx, i_idx], block.dy[env_idx, j_idx], block.dist2[near]
    if env_idx.size <= PAIRS_PER_CHUNK:
        t = _ray_hits(wx, wy, dist2, trig[:, 0], trig[:, 1], None, params, consts)  # (M, R)
    else:
        t = np.empty((env_idx.size, readings.shape[1]))
        for lo in range(0, env_idx.size, PAIRS_PER_CHUNK):
            rows = slice(lo, lo + PAIRS_PER_CHUNK)
            t[rows] = _ray_hits(
                wx[rows], wy[rows], dist2[rows], trig[rows, 0], trig[rows, 1], None, params, consts
            )
    np.minimum(t, scope, out=t)
    # Pairs are grouped by env: reduce each group to its nearest hit.
    boundary = np.empty(env_idx.size, dtype=bool)
    boundary[0] = True
    np.not_equal(env_idx[1:], env_idx[:-1], out=boundary[1:])
    first = boundary.nonzero()[0]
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
    direction = heading_vector(new_heading)
    keep_out = params.radius_m + params.clearance_m
    c2 = xp.where(block.obstacle, block.dist2 - keep_out**2, xp.inf)
    bx = (direction[:, 0:1] * block.dx)[:, :, None] + (direction[:, 1:2] * block.dy)[:, None, :]
    t_hit = xp.min(_first_hit(bx, c2, new_speed[:, None, None]), axis=(1, 2))
    crashed = xp.isfinite(t_hit)
    travel = xp.where(crashed, t_hit, new_speed)
    new_position = travel[:, None] * direction + position
    return Move(new_position, new_heading, new_speed, crashed, direction)


def goal_offset(position: Any, goal: Any) -> tuple[Any, Any]:
    """Vector to the goal (N, 2) and its length (N,)."""
    xp = namespace(position)
    offset = goal - position
    return offset, xp.hypot(offset[:, 0], offset[:, 1])


def observe(
    readings_m: Any, offset: Any, dist: Any, direction: Any, speed: Any, params: NavParams, consts: Tables
) -> Any:
    """The observation vector, layout of the released code (SPEC section 1 table).

    Args:
        readings_m: (N, R) range readings in metres.
        offset, dist: the vector to the goal and its length (:func:`goal_offset`).
        direction: (N, 2) sin, cos of the heading (:func:`heading_vector`).
        speed: (N,) m/s.

    Returns:
        (N, obs_dim) float32: basic rays, goal distance, sin/cos goal bearing, sin/cos
        heading, speed, extra rays.
    """
    xp = namespace(readings_m)
    n_basic = params.num_basic_rays
    rays = readings_m * (1.0 / params.scope_m)
    # Bearing clockwise from north: sin = east offset / d, cos = north offset / d; north at the goal.
    at_goal = dist == 0.0
    bearing = xp.where(at_goal[:, None], consts.north, offset / xp.where(at_goal, 1.0, dist)[:, None])
    obs = xp.concat(
        (
            rays[:, :n_basic],
            (2.0 * (dist / params.distance_scale_m - 0.5))[:, None],
            bearing,
            direction,
            (speed * (2.0 / params.max_speed_mps) - 1.0)[:, None],
            rays[:, n_basic:],
        ),
        axis=1,
    )
    return xp.astype(obs, xp.float32)
