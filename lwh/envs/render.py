"""Top-down RGB frames of one env (``render_mode="rgb_array"``), drawn with numpy only."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from lwh.engine import to_numpy

if TYPE_CHECKING:
    from lwh.envs.batch import NavBatch

FRAME_PX = 480
_BACKGROUND = np.array([245, 245, 240], dtype=np.uint8)
_LOW_BUILDING = np.array([215, 215, 215], dtype=np.uint8)
_OBSTACLE = np.array([90, 90, 100], dtype=np.uint8)
_TRAIL = np.array([240, 140, 20], dtype=np.uint8)
_START = np.array([220, 30, 30], dtype=np.uint8)
_GOAL = np.array([30, 60, 220], dtype=np.uint8)
_UAV = np.array([20, 20, 20], dtype=np.uint8)


def _disk(frame: np.ndarray, col: float, row: float, radius: float, color: np.ndarray) -> None:
    r0, r1 = int(max(row - radius, 0)), int(min(row + radius + 1, frame.shape[0]))
    c0, c1 = int(max(col - radius, 0)), int(min(col + radius + 1, frame.shape[1]))
    if r0 >= r1 or c0 >= c1:
        return
    rr, cc = np.mgrid[r0:r1, c0:c1]
    inside = (rr - row) ** 2 + (cc - col) ** 2 <= radius**2
    frame[r0:r1, c0:c1][inside] = color


def render_frame(batch: NavBatch, i: int, size_px: int = FRAME_PX) -> np.ndarray:
    """Env ``i`` seen from above: the task area plus one cell of margin.

    Obstacles (taller than the flight altitude) are dark, lower buildings light; the start
    is red, the goal blue, the path flown since the reset orange, the UAV black with a
    heading tick.

    Returns:
        (size_px, size_px, 3) uint8, north up.
    """
    p = batch.params
    lo, hi = -p.period_m, (p.num_cells + 1) * p.period_m
    scale = size_px / (hi - lo)
    centres_px = (np.arange(size_px) + 0.5) / scale + lo
    x = centres_px[None, :]  # columns go east
    y = centres_px[::-1][:, None]  # rows go south
    ci = np.floor(x / p.period_m).astype(int)
    cj = np.floor(y / p.period_m).astype(int)
    dist2 = (x - (ci + 0.5) * p.period_m) ** 2 + (y - (cj + 0.5) * p.period_m) ** 2
    gi = np.clip(ci + p.pad_cells, 0, p.grid_size - 1)
    gj = np.clip(cj + p.pad_cells, 0, p.grid_size - 1)
    heights = batch.terrain.heights(i)[gi, gj]
    frame = np.empty((size_px, size_px, 3), dtype=np.uint8)
    frame[:] = _BACKGROUND
    building = dist2 <= p.radius_m**2
    frame[building & (heights <= p.altitude_m)] = _LOW_BUILDING
    frame[building & (heights > p.altitude_m)] = _OBSTACLE

    def to_px(point: np.ndarray) -> tuple[float, float]:
        return (point[0] - lo) * scale, (hi - point[1]) * scale

    for px, py, _ in batch.trails[i]:
        _disk(frame, *to_px(np.array([px, py])), 1.5, _TRAIL)
    _disk(frame, *to_px(to_numpy(batch.start[i])), 5, _START)
    goal_px = p.goal_radius_m * scale
    _disk(frame, *to_px(to_numpy(batch.goal[i])), max(goal_px, 5), _GOAL)
    col, row = to_px(to_numpy(batch.position[i]))
    head = float(batch.heading[i])
    for k in range(1, 12):
        _disk(frame, col + k * np.sin(head), row - k * np.cos(head), 1, _UAV)
    _disk(frame, col, row, 4, _UAV)
    return frame
