"""Plot: matplotlib figures in the paper's panel layouts. Every function returns
``(fig, axes)`` and leaves saving to the caller.

Curves arrive as :class:`Curve` arrays (from :mod:`analysis.figures`): a mean over seeds with
its interval, shaded, and the number of seeds at each step. A curve is solid where all its
seeds contribute and dashed where fewer do (a run still training, a run that stopped early);
the legend gives n.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")  # files only; must precede pyplot

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

SUCCESS_LABEL = "mean success rate"  # over seeds, of the policy's mean action on the evaluation tasks
RETURN_LABEL = "expected return"


@dataclass
class Curve:
    """One cell's curve: arrays of shape (E,) over the grid ``steps``.

    Attributes:
        n: seeds contributing at each step; ``n_max`` the cell's seeds.
        note: shown after n in the legend ("running, 9.0e6 of 1.4e7 steps").
    """

    label: str
    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: np.ndarray
    note: str = ""

    @property
    def n_max(self) -> int:
        return int(self.n.max()) if self.n.size else 0

    def legend(self) -> str:
        n_min = int(self.n[self.n > 0].min()) if (self.n > 0).any() else 0
        n = f"n={self.n_max}" if n_min == self.n_max else f"n={self.n_max}→{n_min}"
        return f"{self.label} ({n}{'; ' + self.note if self.note else ''})"


@dataclass
class Panel:
    title: str
    curves: list[Curve] = field(default_factory=list)
    ylabel: str = SUCCESS_LABEL
    ylim: tuple[float, float] | None = (-0.02, 1.02)
    empty_text: str = "no runs"


def _colors(panels: Sequence[Panel]) -> dict[str, str]:
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = list(dict.fromkeys(c.label for p in panels for c in p.curves))
    return {label: cycle[i % len(cycle)] for i, label in enumerate(labels)}


def draw_curve(ax: plt.Axes, curve: Curve, color: str) -> None:
    """The mean (solid where all seeds contribute, dashed where fewer) and its shaded interval."""
    full = curve.n == curve.n_max
    fewer = (curve.n > 0) & ~full
    dashed = fewer.copy()
    dashed[:-1] |= fewer[1:] & full[:-1]  # from the last full point on, so the line stays connected
    ax.plot(curve.steps, np.where(full, curve.mean, np.nan), color=color, linewidth=1.8, label=curve.legend())
    if fewer.any():
        ax.plot(curve.steps, np.where(dashed, curve.mean, np.nan), color=color, linewidth=1.4, linestyle="--")
    ok = np.isfinite(curve.low) & np.isfinite(curve.high)
    ax.fill_between(curve.steps, curve.low, curve.high, where=ok, color=color, alpha=0.18, linewidth=0)


def plot_panels(
    panels: Sequence[Panel],
    nrows: int,
    ncols: int,
    footer: str | None = None,
    panel_size: tuple[float, float] = (4.6, 3.4),
    legend_size: float = 7.0,
) -> tuple[plt.Figure, np.ndarray]:
    """Curve panels on an ``nrows`` x ``ncols`` grid, row-major; axes beyond the panels are
    hidden. Returns ``(fig, axes)`` with ``axes`` of shape (nrows, ncols)."""
    if len(panels) > nrows * ncols:
        raise ValueError(f"{len(panels)} panels do not fit a {nrows} x {ncols} grid")
    footer_h = 0.0 if not footer else 0.35
    layout = [_legend_layout(p) for p in panels]
    legend_h = 0.16 * max((rows for rows, _ in layout), default=0) * nrows
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(panel_size[0] * ncols, panel_size[1] * nrows + footer_h + legend_h),
        squeeze=False,
        layout="constrained",
    )
    colors = _colors(panels)
    for ax, panel, (_, legend_cols) in zip(axes.flat, panels, layout, strict=False):
        for curve in panel.curves:
            draw_curve(ax, curve, colors[curve.label])
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel("env steps")
        ax.set_ylabel(panel.ylabel)
        if panel.ylim is not None:
            ax.set_ylim(*panel.ylim)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.grid(alpha=0.3)
        last = max((float(c.steps.max()) for c in panel.curves if c.steps.size), default=0.0)
        if panel.curves and last <= 0:
            # Runs that have not evaluated past step 0 (or none at all): an axis from 0, not
            # matplotlib's +-0.05 around a single point.
            ax.set_xlim(0.0, 1.0)
            ax.text(0.5, 0.5, "no evaluation past step 0 yet", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")  # fmt: skip
        if panel.curves:
            # Under the panel: learning curves leave no free corner inside it.
            ax.legend(
                loc="upper center",
                bbox_to_anchor=(0.5, -0.2),
                ncols=legend_cols,
                fontsize=legend_size,
                frameon=False,
            )
        else:
            ax.text(0.5, 0.5, panel.empty_text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    _footer(fig, footer)
    return fig, axes


def _legend_layout(panel: Panel) -> tuple[int, int]:
    """Rows and columns of a panel's legend: two columns for many short labels."""
    n = len(panel.curves)
    cols = 2 if n > 3 and max(len(c.legend()) for c in panel.curves) <= 32 else 1
    return -(-n // cols), cols


def _footer(fig: plt.Figure, footer: str | None) -> None:
    """``footer`` (provenance) in small type under the panels, wrapped to the figure's width."""
    if not footer:
        return
    import textwrap

    width = max(60, int(fig.get_figwidth() * 16.5))  # characters of 6 pt monospace per line
    text = "\n".join(textwrap.wrap(footer, width))
    lines = text.count("\n") + 1
    frac = min(0.3, (0.1 * lines + 0.08) / fig.get_figheight())
    fig.get_layout_engine().set(rect=(0, frac, 1, 1 - frac))
    fig.text(0.005, 0.005, text, fontsize=6, color="0.3", ha="left", va="bottom", family="monospace")


def plot_fig4(panels: Sequence[Panel], footer: str | None = None) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 4: one panel per prior, one curve per algorithm (A3C, without a prior, in each)."""
    return plot_panels(panels, 1, max(1, len(panels)), footer)


def plot_fig6(
    panels: Sequence[Panel], ncols: int, footer: str | None = None
) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 6: a row per prior, a column per σ_h (the paper's 2 x 4), one curve per β."""
    nrows = max(1, -(-len(panels) // max(1, ncols)))
    return plot_panels(panels, nrows, max(1, ncols), footer, panel_size=(4.0, 3.1), legend_size=6.5)


def plot_fig7(panels: Sequence[Panel], footer: str | None = None) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 7: one panel per prior without prior decay (β = 0), one curve per σ_h."""
    return plot_panels(panels, 1, max(1, len(panels)), footer)


def plot_fig8(
    panels: Sequence[Panel], ncols: int, footer: str | None = None
) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 8: success rate (top row) and expected return (bottom row), a column per prior."""
    nrows = max(1, -(-len(panels) // max(1, ncols)))
    return plot_panels(panels, nrows, max(1, ncols), footer)


@dataclass
class Flight:
    """One evaluation episode for Fig. 5: the task and the flown path.

    Attributes:
        trajectory: (T + 1, 3) rows of x (m), y (m), speed (m/s), from the start.
        scenario, params: the task (``lwh.envs.Scenario``) and simulator (``NavParams``).
    """

    title: str
    trajectory: np.ndarray
    scenario: object
    params: object
    success: bool = True


def plot_fig5(flights: Sequence[Flight], footer: str | None = None) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 5: a column per trajectory; the top row the task from above (obstacles above the
    flight altitude, departure red, destination blue, the path coloured by speed), the bottom
    row speed against time. ``axes`` has shape (2, len(flights))."""
    from lwh.viz import draw_buildings

    n = max(1, len(flights))
    fig, axes = plt.subplots(
        2, n, figsize=(4.2 * n, 7.4 + (0.3 if footer else 0)), squeeze=False, layout="constrained",
        gridspec_kw={"height_ratios": [1.45, 1]},
    )  # fmt: skip
    lines = None
    for k, f in enumerate(flights):
        ax_map, ax_speed = axes[0, k], axes[1, k]
        traj = np.asarray(f.trajectory, dtype=float)
        draw_buildings(ax_map, f.scenario, f.params)
        points = traj[:, None, :2]
        lines = LineCollection(
            np.concatenate([points[:-1], points[1:]], axis=1), cmap="viridis", linewidth=2.2
        )
        lines.set_array(traj[1:, 2])
        lines.set_clim(0.0, f.params.max_speed_mps)
        ax_map.add_collection(lines)
        ax_map.plot(*f.scenario.start, "o", color="tab:red", markersize=7, label="departure")
        ax_map.plot(*f.scenario.goal, "o", color="tab:blue", markersize=7, label="destination")
        # Zoom to the flight: the whole task area would make a 200 m path a dot.
        xy = np.vstack([traj[:, :2], np.asarray(f.scenario.goal)[None]])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        half = max(float((hi - lo).max()) / 2 + 150.0, 250.0)
        mid = (lo + hi) / 2
        ax_map.set_xlim(mid[0] - half, mid[0] + half)
        ax_map.set_ylim(mid[1] - half, mid[1] + half)
        ax_map.set_title(f.title + ("" if f.success else " [no success]"), fontsize=9)
        ax_map.legend(loc="upper right", fontsize=7)
        ax_speed.plot(np.arange(len(traj)), traj[:, 2], color="tab:orange")
        ax_speed.set_xlabel("time step (s)")
        ax_speed.set_ylabel("speed (m/s)")
        ax_speed.set_ylim(0.0, f.params.max_speed_mps * 1.05)
        ax_speed.grid(alpha=0.3)
    if lines is not None:
        fig.colorbar(lines, ax=axes[0, :].tolist(), label="speed (m/s)", shrink=0.8)
    _footer(fig, footer)
    return fig, axes


def plot_fig9(scenario: object, params: object, footer: str | None = None) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 9: (a) every building's height, padding included, the task area outlined; (b) the
    obstacles of the task area at flight altitude (``lwh.viz.plot_overview``)."""
    from lwh.viz import plot_overview

    fig, axes = plot_overview(scenario, params)  # type: ignore[arg-type]
    _footer(fig, footer)
    return fig, np.asarray(axes)
