"""Compute: runs -> cells (one configuration, its seeds) and their per-seed arrays.

A cell is every run of one experiment with the same config except the seed: the named config
columns (``CELL_COLUMNS``) and every other logged param (its *variant*), tracking, sweep and
resume settings aside. So runs that differ in any setting are never averaged together, and a
label names the setting where two cells would otherwise look alike.

Which runs a cell averages, per seed:

- a FINISHED run, else a RUNNING one (drawn as far as it got, marked partial), the newest first;
  the others of that seed are listed as superseded;
- FAILED and KILLED runs are listed, never averaged in;
- a seed that other cells of the same artifact have and this one lacks is listed as missing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from typing import Any

import numpy as np
import pandas as pd

from analysis.load import MISSING, Dataset, on_grid
from analysis.paper import ALGO_ORDER, PRIOR_ORDER, algo_name, prior_name
from lwh.identity import KEY_EXCLUDED, KEY_EXCLUDED_PREFIXES, neutral_values
from lwh.tracking.previous import run_that_counts

#: Config columns that identify a cell, with the experiment; the seed is what varies inside.
CELL_COLUMNS = ["algo", "prior", "sigma_h", "beta", "reward", "env", "update", "budget"]
#: Params outside a cell's identity: the seed, and what the run key leaves out (settings that
#: do not change what a run computes), and Hydra's own settings.
IGNORED_PARAMS = {"seed", *KEY_EXCLUDED}
IGNORED_PREFIXES = (*KEY_EXCLUDED_PREFIXES, "hydra.")
USED_STATUSES = ("FINISHED", "RUNNING", "SCHEDULED")


@dataclass
class Cell:
    """One configuration and the runs it averages.

    Attributes:
        config: ``experiment`` and the ``CELL_COLUMNS`` values.
        variant: the other params its runs share (text).
        runs: the averaged runs (rows of ``Dataset.runs``), one per seed, by seed.
        excluded: runs not averaged in, with a ``reason`` column.
        missing_seeds: seeds other cells of the same selection have and this one lacks.
        label: legend text, set by :func:`label_cells`.
    """

    config: dict[str, Any]
    variant: dict[str, str]
    runs: pd.DataFrame
    excluded: pd.DataFrame
    missing_seeds: list[int] = field(default_factory=list)
    label: str = ""

    @property
    def seeds(self) -> list[int]:
        return [int(s) for s in self.runs["seed"]]

    @property
    def run_ids(self) -> list[str]:
        return list(self.runs["run_id"])

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def n_running(self) -> int:
        return int((self.runs["status"] != "FINISHED").sum())

    @property
    def failed(self) -> pd.DataFrame:
        return self.excluded[self.excluded["status"].isin(["FAILED", "KILLED"])]

    def get(self, column: str) -> Any:
        return self.config[column]


def _variant(params: dict[str, str]) -> dict[str, str]:
    """The params besides the cell columns. A null value, or a later setting at the value that
    keeps the old behaviour (its neutral value, ``lwh.identity.neutral_values``:
    ``algo.policy_loss=a2c``, ``algo.reward_scale=1.0``), counts as not logged, so that runs
    trained before the setting existed share a cell with those trained after."""
    neutral = neutral_text()
    return {
        k: v
        for k, v in params.items()
        if k not in IGNORED_PARAMS
        and not k.startswith(IGNORED_PREFIXES)
        and k not in _CELL_PARAMS
        and v not in ("None", "null")
        and neutral.get(k) != v
    }


@cache
def neutral_text() -> dict[str, str]:
    """The neutral values (``lwh.identity.neutral_values``) as MLflow holds them (``str`` of
    each). Read when first needed: the algorithms that declare them import torch."""
    return {k: str(v) for k, v in neutral_values().items()}


#: The params of the cell columns, and their copies under the group's name.
_CELL_PARAMS = {"algo", "prior", "sigma_h", "beta", "reward", "env", "algo.update", "train.total_steps"}
_CELL_PARAMS |= {"algo.name", "prior.name", "reward.name", "env.preset"}


def _sort_key(cell: Cell) -> tuple:
    c = cell.config
    algo = ALGO_ORDER.index(c["algo"]) if c["algo"] in ALGO_ORDER else len(ALGO_ORDER)
    prior = PRIOR_ORDER.index(c["prior"]) if c["prior"] in PRIOR_ORDER else len(PRIOR_ORDER)

    def num(v: Any) -> float:
        return -1.0 if v is None or pd.isna(v) else float(v)

    return (
        c["experiment"],
        algo,
        c["algo"],
        prior,
        c["prior"],
        num(c["sigma_h"]),
        num(c["beta"]),
        c["reward"],
        c["env"],
        c["update"],
        num(c["budget"]),
        sorted(cell.variant.items()),
    )


def make_cells(ds: Dataset, finished_only: bool = False) -> list[Cell]:
    """Group ``ds``'s runs into cells (sorted: experiment, algorithm, prior, σ_h, β, ...).

    Args:
        finished_only: leave RUNNING runs out too (listed as excluded, "still running").
    """
    by_run: dict[str, dict[str, str]] = {}
    for rid, key, value in zip(ds.params["run_id"], ds.params["key"], ds.params["value"], strict=True):
        by_run.setdefault(rid, {})[key] = value
    groups: dict[tuple, list[int]] = {}
    variants: dict[tuple, dict[str, str]] = {}
    records = ds.runs.to_dict("records")
    for i, row in enumerate(records):
        if pd.isna(row["algo"]) or pd.isna(row["seed"]):
            continue  # no training run: an Optuna study's parent run
        variant = _variant(by_run.get(row["run_id"], {}))
        key = (row["experiment"], *(_hashable(row[c]) for c in CELL_COLUMNS), tuple(sorted(variant.items())))
        groups.setdefault(key, []).append(i)
        variants[key] = variant
    cells = []
    for key, rows in groups.items():
        used, excluded = _choose([records[i] for i in rows], finished_only)
        runs = ds.runs.iloc[rows]
        config = {"experiment": key[0], **{c: records[rows[0]][c] for c in CELL_COLUMNS}}
        used_runs = runs.set_index("run_id").loc[used].reset_index()[ds.runs.columns]
        excluded_runs = runs.set_index("run_id").loc[list(excluded)].reset_index()[ds.runs.columns]
        excluded_runs["reason"] = list(excluded.values())
        cells.append(Cell(config, variants[key], used_runs, excluded_runs))
    cells.sort(key=_sort_key)
    mark_missing(cells)
    return cells


def select(cells: Sequence[Cell], keep: Callable[[dict[str, Any]], bool]) -> list[Cell]:
    """The cells whose config ``keep`` accepts, their missing seeds counted among themselves."""
    chosen = [replace(c, missing_seeds=[], label="") for c in cells if keep(c.config)]
    mark_missing(chosen)
    return chosen


def _hashable(v: Any) -> Any:
    return None if v is None or (not isinstance(v, str) and pd.isna(v)) else v


def _choose(runs: list[dict[str, Any]], finished_only: bool) -> tuple[list[str], dict[str, str]]:
    """Of one cell's runs: the run ids averaged (one per seed, by seed) and the others with why."""
    statuses = ("FINISHED",) if finished_only else USED_STATUSES
    usable = [r for r in runs if r["status"] in statuses]
    # Of each seed's runs, the one that counts (the newest finished, else the newest) is averaged.
    seeds: dict[Any, list[dict[str, Any]]] = {}
    for r in usable:
        seeds.setdefault(r["seed"], []).append(r)
    first: dict[Any, str] = {}
    for seed in sorted(seeds):
        counts = run_that_counts(seeds[seed], lambda r: r["status"], lambda r: r["start_time"])
        assert counts is not None
        first[seed] = counts["run_id"]
    used = list(first.values())
    excluded = {}
    for r in runs:
        if r["run_id"] in used:
            continue
        if r in usable:
            excluded[r["run_id"]] = f"superseded by {first[r['seed']][:8]} (same seed)"
        elif r["status"] in ("RUNNING", "SCHEDULED"):
            excluded[r["run_id"]] = "still running (finished runs only)"
        else:
            excluded[r["run_id"]] = r["status"]
    return used, excluded


def mark_missing(cells: Sequence[Cell]) -> None:
    """Set each cell's missing seeds: those that another of ``cells`` has, or failed, and it lacks."""
    expected = sorted({s for c in cells for s in c.seeds} | {int(s) for c in cells for s in c.failed["seed"]})
    for c in cells:
        c.missing_seeds = [s for s in expected if s not in c.seeds]


def without_prior(variant: dict[str, str]) -> dict[str, str]:
    """A variant without the prior's own params (which differ with the prior column)."""
    return {k: v for k, v in variant.items() if not k.startswith("prior.") and k != "algo.use_prior"}


# -- labels ---------------------------------------------------------------------------------------


def describe(column: str, value: Any) -> str:
    """A config value as the legend and the tables write it."""
    if column == "algo":
        return algo_name(value)
    if column == "prior":
        return prior_name(value)
    if column in ("sigma_h", "beta"):
        return f"{'σ_h' if column == 'sigma_h' else 'β'} = {value:g}"
    if column == "budget":
        return f"{value:.2g} steps"
    return f"{column}={value}"


def label_cells(cells: Sequence[Cell], shown: Sequence[str]) -> None:
    """Set each cell's label to its ``shown`` columns, plus whatever else (a config column,
    then a variant param, then the experiment) tells apart cells with the same shown values."""
    for c, text in zip(cells, distinguish([(c.config, c.variant) for c in cells], shown), strict=True):
        c.label = text


def distinguish(items: Sequence[tuple[dict[str, Any], dict[str, str]]], shown: Sequence[str]) -> list[str]:
    """Labels for ``(config, variant)`` pairs: the ``shown`` columns, then the config columns,
    variant params and experiment that differ among pairs with the same shown values
    ("LwH, update=a3c"; a later setting a variant leaves out shows its neutral value)."""
    by_shown: dict[tuple, list[int]] = {}
    for i, (config, _) in enumerate(items):
        by_shown.setdefault(tuple(_hashable(config[s]) for s in shown), []).append(i)
    labels = [""] * len(items)
    for group in by_shown.values():
        configs = [items[i][0] for i in group]
        variants = [items[i][1] for i in group]
        extra = [
            col
            for col in CELL_COLUMNS
            if col not in shown and col in configs[0] and len({_hashable(c[col]) for c in configs}) > 1
        ]
        keys = sorted({k for v in variants for k in v})
        varying = [k for k in keys if len({v.get(k, MISSING) for v in variants}) > 1]
        several_experiments = len({c.get("experiment") for c in configs}) > 1
        for i, config, variant in zip(group, configs, variants, strict=True):
            parts = [describe(s, config[s]) for s in shown]
            details = [describe(col, config[col]) for col in extra]
            details += [f"{k}={variant.get(k, neutral_text().get(k, MISSING))}" for k in varying]
            if several_experiments:
                details.append(f"experiment {config['experiment']}")
            labels[i] = ", ".join(parts + details)
    return labels


# -- per-seed arrays ------------------------------------------------------------------------------


def wide_grid(ds: Dataset, metric: str) -> pd.DataFrame:
    """:func:`analysis.load.on_grid` as a table: a row per run, a column per grid step."""
    return on_grid(ds, metric).pivot(index="run_id", columns="step", values="value")


def curves(
    ds: Dataset, cell: Cell, metric: str, wide: pd.DataFrame | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A cell's curves of ``metric`` on the common grid (``wide``: :func:`wide_grid`, made
    here if not given).

    Returns:
        ``steps`` (E,) and ``values`` (S, E), seeds in ``cell.runs`` order, NaN past a run's
        last logged step.
    """
    wide = wide_grid(ds.subset(cell.run_ids), metric) if wide is None else wide
    table = wide.reindex(cell.run_ids).dropna(axis=1, how="all")
    return table.columns.to_numpy(dtype=np.int64), table.to_numpy(dtype=float)


def finals(ds: Dataset, cell: Cell, metric: str = "eval/success_rate") -> dict[str, np.ndarray]:
    """Per seed (S,), in ``cell.runs`` order: ``final`` (the last logged value), ``best``
    (the maximum over the run's history), ``step`` (the step of the last value)."""
    m = ds.metrics[(ds.metrics["metric"] == metric) & ds.metrics["run_id"].isin(cell.run_ids)]
    m = m.sort_values(["run_id", "step"])
    last = m.groupby("run_id")[["step", "value"]].last().reindex(cell.run_ids)
    best = m.groupby("run_id")["value"].max().reindex(cell.run_ids)
    return {
        "final": last["value"].to_numpy(dtype=float),
        "best": best.to_numpy(dtype=float),
        "step": last["step"].to_numpy(dtype=float),
    }
