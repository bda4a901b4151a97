"""Compute for the figures: cells -> panels of :class:`analysis.plots.Curve` arrays in the
paper's layouts, and the flights and map of Figs. 5 and 9 (tasks rebuilt with ``lwh.envs``)."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import pandas as pd

from analysis import paper, stats
from analysis.cells import Cell, curves, distinguish, wide_grid
from analysis.load import MISSING, TRAJECTORY_ARTIFACT, AnalysisError, Dataset, parse_mapping
from analysis.plots import RETURN_LABEL, SUCCESS_LABEL, Curve, Flight, Panel
from analysis.tables import sci
from lwh.schema import EvalSchema

SUCCESS = "eval/success_rate"
RETURN = "eval/return"
LETTERS = "abcdefghijklmnopqrstuvwxyz"
ROMAN = ["I", "II", "III", "IV", "V", "VI", "VII", "VIII"]


def cell_note(ds: Dataset, cell: Cell, metric: str) -> str:
    """What the legend says beside n: runs still training (and how far the least advanced
    got), missing seeds, failed runs."""
    notes = []
    running = cell.runs.loc[cell.runs["status"] != "FINISHED", "run_id"]
    if len(running):
        m = ds.metrics[(ds.metrics["metric"] == metric) & ds.metrics["run_id"].isin(running)]
        reached = m.groupby("run_id")["step"].max().min() if len(m) else 0
        notes.append(f"{len(running)} running, at {sci(reached)} of {sci(cell.config['budget'])} steps")
    if cell.missing_seeds:
        notes.append(f"seed {', '.join(map(str, cell.missing_seeds))} missing")
    for status, n in cell.failed["status"].value_counts().sort_index().items():
        notes.append(f"{n} {str(status).lower()}, not shown")
    return ", ".join(notes)


def make_curve(ds: Dataset, cell: Cell, metric: str, label: str, grid: pd.DataFrame) -> Curve:
    steps, values = curves(ds, cell, metric, grid)
    s = stats.curve_summary(values)
    return Curve(label, steps, s["mean"], s["low"], s["high"], s["n"], cell_note(ds, cell, metric))


def priors_of(cells: Sequence[Cell]) -> list[str]:
    """The priors to give a panel each, in the paper's order; "none" (A3C) only if alone."""
    found = sorted(
        {c.config["prior"] for c in cells}, key=lambda p: paper.order_key([p], paper.PRIOR_ORDER)[p]
    )
    return [p for p in found if p != "none"] or found


def _panel_curves(
    ds: Dataset, cells: Sequence[Cell], metric: str, shown: Sequence[str], grid: pd.DataFrame
) -> list:
    labels = distinguish([(c.config, c.variant) for c in cells], shown)
    for c, label in zip(cells, labels, strict=True):
        c.label = label  # for the provenance
    return [make_curve(ds, c, metric, label, grid) for c, label in zip(cells, labels, strict=True)]


def _in_prior(cells: Sequence[Cell], prior: str) -> list[Cell]:
    return [c for c in cells if c.config["prior"] in (prior, "none")]


def fig4(ds: Dataset, cells: Sequence[Cell], metric: str = SUCCESS) -> list[Panel]:
    """One panel per prior, a curve per algorithm cell; cells without a prior in each."""
    grid = wide_grid(ds, metric)
    return [
        Panel(
            paper.FIG4_TITLE.format(letter=LETTERS[i], prior=paper.prior_name(p)),
            _panel_curves(ds, _in_prior(cells, p), metric, ["algo"], grid),
        )
        for i, p in enumerate(priors_of(cells))
    ]


def fig6(ds: Dataset, cells: Sequence[Cell], metric: str = SUCCESS) -> tuple[list[Panel], int]:
    """A panel per (prior, σ_h), row-major (the paper's (a)-(h)), a curve per β."""
    grid = wide_grid(ds, metric)
    sigmas = sorted({float(c.config["sigma_h"]) for c in cells})
    panels = []
    for p in priors_of(cells):
        for s in sigmas:
            here = [c for c in cells if c.config["prior"] == p and np.isclose(c.config["sigma_h"], s)]
            title = paper.FIG6_TITLE.format(letter=LETTERS[len(panels)], prior=paper.prior_name(p), sigma_h=s)
            panels.append(Panel(title, _panel_curves(ds, here, metric, ["beta"], grid)))
    return panels, max(1, len(sigmas))


def fig7(ds: Dataset, cells: Sequence[Cell], metric: str = SUCCESS) -> list[Panel]:
    """A panel per prior, a curve per σ_h (runs without prior decay, β = 0)."""
    grid = wide_grid(ds, metric)
    return [
        Panel(
            paper.FIG7_TITLE.format(letter=LETTERS[i], prior=paper.prior_name(p)),
            _panel_curves(ds, [c for c in cells if c.config["prior"] == p], metric, ["sigma_h"], grid),
        )
        for i, p in enumerate(priors_of(cells))
    ]


def fig8(ds: Dataset, cells: Sequence[Cell]) -> tuple[list[Panel], int]:
    """Success rate (a row) and expected return (a row), a column per prior, a curve per
    algorithm cell (LwH's σ_h told apart)."""
    priors = priors_of(cells)
    panels = []
    for metric, ylabel, ylim in ((SUCCESS, SUCCESS_LABEL, (-0.02, 1.02)), (RETURN, RETURN_LABEL, None)):
        grid = wide_grid(ds, metric)
        for p in priors:
            title = paper.FIG8_TITLE.format(
                letter=LETTERS[len(panels)], what=paper.FIG8_TITLES[metric], prior=paper.prior_name(p)
            )
            panels.append(
                Panel(title, _panel_curves(ds, _in_prior(cells, p), metric, ["algo"], grid), ylabel, ylim)
            )
    return panels, max(1, len(priors))


# -- Fig. 5 and Fig. 9: tasks rebuilt from the logged params --------------------------------------------


def _env_params(params: dict[str, str]) -> tuple[str, dict[str, Any], int, int, str]:
    preset = params.get("env.preset", params.get("env", "paper"))
    if preset == "gym":
        raise AnalysisError("a gymnasium task (env=gym) has no UAV map to draw")
    overrides = parse_mapping(params.get("env.overrides", "{}"))
    episodes = int(params.get("eval.episodes", 100))
    seed = int(params.get("eval.seed", EvalSchema.seed))
    return preset, overrides, episodes, seed, params.get("reward", "sparse")


@lru_cache(maxsize=8)
def _tasks(preset: str, overrides: str, episodes: int, seed: int, reward: str) -> tuple[Any, Any]:
    """The evaluation tasks as a run saw them: episode k is the first task of env k, the env
    seeded ``eval.seed + k`` (lwh.evaluation); the vector env is reset with ``eval.seed``."""
    from lwh.envs import UavNavVectorEnv, make_params

    params = make_params(preset, **parse_mapping(overrides))
    env = UavNavVectorEnv(episodes, preset=params, reward=reward)
    env.reset(seed=seed)
    return env, params


def task_of(params: dict[str, str], episode: int) -> tuple[Any, Any]:
    """``(scenario, NavParams)`` of evaluation episode ``episode`` of a run with ``params``."""
    preset, overrides, episodes, seed, reward = _env_params(params)
    env, nav = _tasks(preset, repr(overrides), episodes, seed, reward)
    return env.scenario(episode), nav


def _candidates(cells: Sequence[Cell]) -> list[Cell]:
    """Cells to take flights from, best first: the preset's own runs (tagged with their sweep
    cell), the paper's setting (σ_h 0.4, β 5e-5), the most finished seeds."""

    def rank(c: Cell) -> tuple:
        tagged = int((c.runs["sweep_cell"] != MISSING).sum())
        paper_setting = all(np.isclose(c.config[k], v) for k, v in paper.TABLE_I_LWH.items())
        return (-tagged, not paper_setting, -int((c.runs["status"] == "FINISHED").sum()))

    return sorted(cells, key=rank)


def fig5(
    ds: Dataset, cells: Sequence[Cell], algo: str = "lwh", count: int = 4
) -> tuple[list[Flight], list[str]]:
    """The paper's Fig. 5: ``count`` evaluation flights of learned ``algo`` policies, the
    first from the first prior and the rest from the last (I: SenAvo-Pri; II-IV: Naive-Pri),
    successful episodes first, no task twice. Per prior the run is the lowest seed of the cell chosen by
    :func:`_candidates` that has trajectories.

    Returns:
        The flights and the run ids they come from.
    """
    mine = [c for c in cells if c.config["algo"] == algo]
    priors = priors_of(mine)
    if not priors:
        raise AnalysisError(
            f"fig5 draws {algo} runs; there are none in {', '.join(ds.experiments) or 'the data'}"
        )
    share = [1] * (len(priors) - 1) + [count - (len(priors) - 1)] if len(priors) > 1 else [count]
    flights: list[Flight] = []
    used: list[str] = []
    shown: set[int] = set()
    for prior, k in zip(priors, share, strict=False):
        options = _candidates([c for c in mine if c.config["prior"] == prior])
        for cell in options:  # the first with trajectories
            traj = ds.trajectories_of(cell.run_ids)
            if not traj.empty:
                break
        if traj.empty:
            cell = options[0]
            raise AnalysisError(
                f"fig5 needs the final evaluation's trajectories ({TRAJECTORY_ARTIFACT}) of "
                f"{paper.algo_name(algo)} with {paper.prior_name(prior)} "
                f"(runs {', '.join(r[:8] for r in cell.run_ids)}); "
                f"{ds.source.get('export') or ds.source.get('tracking_uri')} has none: export with "
                f"--trajectories N, or read the MLflow store (--tracking-uri) that holds the artifacts"
            )
        run_id = next(r for r in cell.run_ids if r in set(traj["run_id"]))
        mine_traj = traj[traj["run_id"] == run_id]
        episodes = mine_traj.groupby("episode")["success"].first()
        # Successful episodes first; each task once (every run evaluates on the same tasks).
        order = sorted(episodes.index, key=lambda e: (e in shown, not episodes[e], e))[:k]
        shown.update(order)
        params = ds.params_of(run_id)
        for e in order:
            rows = mine_traj[mine_traj["episode"] == e].sort_values("t")
            path = rows[["x", "y", "speed_mps"]].to_numpy(dtype=float)
            scenario, nav = task_of(params, int(e))
            if np.hypot(*(path[0, :2] - np.asarray(scenario.start))) > 0.5:
                raise AnalysisError(
                    f"run {run_id[:8]} episode {e} starts at {path[0, :2].round(1)} but its rebuilt task "
                    f"departs from {np.round(scenario.start, 1)}: its logged env params do not give its tasks"
                )
            title = paper.FIG5_TITLE.format(
                letter=LETTERS[len(flights)],
                roman=ROMAN[len(flights)],
                algo=paper.algo_name(algo),
                prior=paper.prior_name(prior),
            )
            flights.append(
                Flight(
                    f"{title}\nseed {rows_seed(ds, run_id)}, episode {e}",
                    path,
                    scenario,
                    nav,
                    bool(episodes[e]),
                )
            )
        used.append(run_id)
    return flights, used


def rows_seed(ds: Dataset, run_id: str) -> int:
    return int(ds.runs.loc[ds.runs["run_id"] == run_id, "seed"].iloc[0])


def fig9(ds: Dataset) -> tuple[Any, Any, dict[str, Any]]:
    """The environment of the runs (their most common env; else env=paper) at the first
    evaluation task: ``(scenario, NavParams, what)``."""
    params: dict[str, str] = {}
    if len(ds.runs):
        envs = ds.runs[ds.runs["env"] != "gym"]
        if len(envs):
            env = envs["env"].mode().iloc[0]
            params = ds.params_of(envs.loc[envs["env"] == env, "run_id"].iloc[0])
    preset, overrides, _, seed, _ = _env_params(params)
    scenario, nav = task_of(params, 0)
    return scenario, nav, {"env": preset, "overrides": overrides, "eval_seed": seed, "episode": 0}
