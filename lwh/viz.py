"""Matplotlib figures of the simulator: trajectories with speed (Fig. 5) and the map (Fig. 9).

Plot functions return ``(fig, axes)`` and leave saving to the caller.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.patches import Circle

from lwh.envs.params import NavParams
from lwh.envs.scenario import Scenario


def _cells(params: NavParams, margin: int) -> tuple[np.ndarray, np.ndarray]:
    idx = np.arange(-margin, params.num_cells + margin)
    return np.meshgrid(idx, idx, indexing="ij")


def draw_buildings(ax: plt.Axes, scenario: Scenario, params: NavParams, margin: int = 1) -> None:
    """Obstacle buildings (taller than the flight altitude) as grey discs."""
    ci, cj = _cells(params, margin)
    heights = scenario.heights[ci + params.pad_cells, cj + params.pad_cells]
    keep = heights > params.altitude_m
    discs = [
        Circle(((i + 0.5) * params.period_m, (j + 0.5) * params.period_m), params.radius_m)
        for i, j in zip(ci[keep], cj[keep], strict=True)
    ]
    ax.add_collection(PatchCollection(discs, facecolor="0.55", edgecolor="0.35", linewidth=0.5))
    lo, hi = -margin * params.period_m, (params.num_cells + margin) * params.period_m
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def plot_trajectory(
    scenario: Scenario,
    trajectory: np.ndarray,
    params: NavParams,
    title: str | None = None,
) -> tuple[plt.Figure, Sequence[plt.Axes]]:
    """A task seen from above with the flown path coloured by speed, and speed vs time.

    Args:
        trajectory: (T + 1, 3) rows of x (m), y (m), speed (m/s), from the start.
    """
    trajectory = np.asarray(trajectory, dtype=float)
    if trajectory.ndim != 2 or trajectory.shape[1] != 3:
        raise ValueError(f"trajectory must have shape (T, 3): x, y, speed; got {trajectory.shape}")
    fig, (ax_map, ax_speed) = plt.subplots(
        1, 2, figsize=(10, 4.6), gridspec_kw={"width_ratios": [1.15, 1]}, constrained_layout=True
    )
    draw_buildings(ax_map, scenario, params)
    points = trajectory[:, None, :2]
    segments = np.concatenate([points[:-1], points[1:]], axis=1)
    lines = LineCollection(segments, cmap="viridis", linewidth=2.0)
    lines.set_array(trajectory[1:, 2])
    lines.set_clim(0.0, params.max_speed_mps)
    ax_map.add_collection(lines)
    fig.colorbar(lines, ax=ax_map, label="speed (m/s)", shrink=0.8)
    ax_map.plot(*scenario.start, "o", color="tab:red", markersize=8, label="departure")
    ax_map.plot(*scenario.goal, "o", color="tab:blue", markersize=8, label="destination")
    ax_map.legend(loc="upper right", fontsize=8)
    ax_speed.plot(np.arange(trajectory.shape[0]), trajectory[:, 2], color="tab:orange")
    ax_speed.set_xlabel("time step (s)")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.set_ylim(0.0, params.max_speed_mps * 1.05)
    ax_speed.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig, (ax_map, ax_speed)


def plot_overview(scenario: Scenario, params: NavParams) -> tuple[plt.Figure, Sequence[plt.Axes]]:
    """The environment (Fig. 9): (a) every building's height over the map, padding included,
    with the task area outlined; (b) the obstacle layout of the task area at flight altitude."""
    fig, (ax_all, ax_obst) = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    pad, period = params.pad_cells, params.period_m
    extent = (-pad * period, (params.num_cells + pad) * period)
    image = ax_all.imshow(
        scenario.heights.T,
        origin="lower",
        extent=(*extent, *extent),
        cmap="cividis",
        interpolation="nearest",
    )
    fig.colorbar(image, ax=ax_all, label="building height (m)", shrink=0.8)
    side = params.num_cells * period
    ax_all.plot([0, side, side, 0, 0], [0, 0, side, side, 0], color="tab:red", linewidth=1.2)
    ax_all.set_title("(a) buildings, padding included; task area in red")
    ax_all.set_xlabel("east (m)")
    ax_all.set_ylabel("north (m)")
    draw_buildings(ax_obst, scenario, params, margin=0)
    ax_obst.plot(*scenario.start, "o", color="tab:red", label="departure")
    ax_obst.plot(*scenario.goal, "o", color="tab:blue", label="destination")
    ax_obst.legend(loc="upper right", fontsize=8)
    ax_obst.set_title(f"(b) obstacles above {params.altitude_m:.0f} m")
    return fig, (ax_all, ax_obst)
