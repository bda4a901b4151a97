"""Compute and render Table I (success rates beside the paper's) and Table II (the logged
hyperparameters beside the paper's)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis import stats
from analysis.cells import (
    Cell,
    curves,
    describe,
    distinguish,
    finals,
    label_cells,
    neutral_text,
    wide_grid,
    without_prior,
)
from analysis.load import Dataset
from analysis.paper import (
    TABLE_I,
    TABLE_I_LWH,
    TABLE_I_SETTING,
    TABLE_II,
    PaperValue,
    algo_name,
    prior_name,
)
from lwh.identity import neutral_values_of

SUCCESS = "eval/success_rate"
#: The success rate whose first crossing the curve tables report, and their columns for it.
REACH = 0.8
FIRST_COLUMN = f"first_{REACH:g}_per_seed"
REACHED_COLUMN = f"reached_{REACH:g}"


def paper_value(config: dict[str, Any]) -> PaperValue | None:
    """The paper's Table I entry for a cell whose config is the paper's setting, else None."""
    entry = TABLE_I.get((config["algo"], config["prior"]))
    if entry is None or any(config.get(k) != v for k, v in TABLE_I_SETTING.items()):
        return None
    if config["algo"] == "lwh" and any(not np.isclose(config[k], v) for k, v in TABLE_I_LWH.items()):
        return None
    return entry


def _budget(cell: Cell) -> int:
    b = cell.config["budget"]
    return 0 if b is None or pd.isna(b) else int(b)


def sci(v: float) -> str:
    """Env steps as 1.4e7."""
    return f"{float(v):.1e}".replace("e+0", "e").replace("e+", "e")


def _seeds_text(values: np.ndarray, digits: int = 2) -> str:
    return " ".join("nan" if not np.isfinite(v) else f"{v:.{digits}f}" for v in values)


def table1(ds: Dataset, cells: Sequence[Cell], final_evaluations: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per cell: final success (last evaluation) and best during training per seed,
    their mean, IQM and bootstrap interval, the paper's value and what it measures.

    Args:
        final_evaluations: optional ``run_id, final_success`` (a run's final policy on more
            tasks, ``python -m lwh.evaluation``), shown per seed and averaged.
    """
    label_cells(cells, ["algo", "prior"])
    more = (
        {}
        if final_evaluations is None
        else dict(zip(final_evaluations["run_id"], final_evaluations["final_success"], strict=True))
    )
    rows = []
    for cell in cells:
        f = finals(ds, cell, SUCCESS)
        final, best = stats.summarise(f["final"]), stats.summarise(f["best"])
        paper = paper_value(cell.config)
        reached = int(np.nanmin(f["step"])) if np.isfinite(f["step"]).any() else 0
        extra = np.array([more.get(r, np.nan) for r in cell.run_ids], dtype=float)
        rows.append(
            {
                **cell.config,
                "label": cell.label,
                "n": cell.n,
                "n_running": cell.n_running,
                "seeds": " ".join(map(str, cell.seeds)),
                "missing_seeds": " ".join(map(str, cell.missing_seeds)),
                "not_averaged": "; ".join(
                    f"{r['run_id'][:8]} seed {r['seed']}: {r['reason']}" for _, r in cell.excluded.iterrows()
                ),
                "steps_reached": reached,
                "partial": bool(cell.n_running) or reached < _budget(cell),
                **{f"final_{k}": v for k, v in final.items() if k != "n"},
                "final_per_seed": _seeds_text(f["final"]),
                **{f"best_{k}": v for k, v in best.items() if k != "n"},
                "best_per_seed": _seeds_text(f["best"]),
                "final_more_tasks_mean": float(np.nanmean(extra)) if np.isfinite(extra).any() else np.nan,
                "final_more_tasks_per_seed": _seeds_text(extra, 3) if np.isfinite(extra).any() else "",
                "paper": np.nan if paper is None else paper.value,
                "paper_statistic": "" if paper is None else paper.statistic,
                "runs": " ".join(r[:8] for r in cell.run_ids),
                "git_commits": " ".join(sorted({c[:7] for c in cell.runs["git_commit"]})),
            }
        )
    return pd.DataFrame(rows)


def millions(v: float) -> str:
    """Env steps as "10.5 M" (exact to the half-million evaluation grid); "" for NaN."""
    return "" if v is None or not np.isfinite(v) else f"{float(v) / 1e6:.1f} M"


def _on_grid(steps: np.ndarray, values: np.ndarray, threshold: float) -> tuple[float, float, np.ndarray]:
    """From a cell's curves on the common grid (S, E): the mean curve's peak and its step, over
    the grid points up to the least advanced seed's last one (the mean of the seeds with a
    value there); and per seed the first grid step at which the value is at least
    ``threshold`` (NaN where it never is). No peak if a seed has no point at all; no step
    for a peak of 0 (a flat curve)."""
    finite = np.isfinite(values)
    reach = values >= threshold  # NaN compares False
    first = np.where(reach.any(axis=1), steps[np.argmax(reach, axis=1)] if steps.size else np.nan, np.nan)
    if values.size == 0 or not finite.any(axis=1).all():
        return np.nan, np.nan, first.astype(float)
    last = values.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1)
    head = values[:, : int(last.min()) + 1]
    avg = np.nanmean(head, axis=0)  # curves() drops the points no seed has
    i = int(np.nanargmax(avg))
    return float(avg[i]), float(steps[i]) if avg[i] > 0 else np.nan, first.astype(float)


def curve_table(
    ds: Dataset,
    cells: Sequence[Cell],
    metric: str = SUCCESS,
    also: Sequence[str] = (),
) -> pd.DataFrame:
    """A row per curve of a figure: the cell's final and best ``metric`` per seed with the
    mean's bootstrap interval, its mean curve's peak and where, and when each seed first
    reached ``REACH`` (``reached`` counts the seeds that did); for each metric in ``also``,
    the final value per seed and its mean.

    ``steps_reached`` is the least advanced seed's last logged step (0 if a seed has none);
    ``peak_step`` and the first steps are grid steps (:func:`analysis.load.on_grid`)."""
    labels = distinguish([(c.config, c.variant) for c in cells], ["algo", "prior"])
    wide = wide_grid(ds, metric)
    rows = []
    for cell, label in zip(cells, labels, strict=True):
        f = finals(ds, cell, metric)
        final, best = stats.summarise(f["final"]), stats.summarise(f["best"])
        peak, peak_step, first = _on_grid(*curves(ds, cell, metric, wide), REACH)
        row = {
            "cell": label,
            "experiment": cell.config["experiment"],
            **{k: cell.config.get(k) for k in ("algo", "prior", "sigma_h", "beta", "reward")},
            "n": cell.n,
            "n_running": cell.n_running,
            "seeds": " ".join(map(str, cell.seeds)),
            "missing_seeds": " ".join(map(str, cell.missing_seeds)),
            "steps_reached": int(f["step"].min()) if len(f["step"]) and np.isfinite(f["step"]).all() else 0,
            **{f"final_{k}": v for k, v in final.items() if k not in ("n", "iqm")},
            "final_per_seed": _seeds_text(f["final"]),
            "best_mean": best["mean"],
            "best_per_seed": _seeds_text(f["best"]),
            "peak_of_mean": peak,
            "peak_step": peak_step,
            FIRST_COLUMN: " ".join("never" if np.isnan(v) else str(int(v)) for v in first),
            REACHED_COLUMN: f"{int(np.isfinite(first).sum())} of {cell.n}",
        }
        for other in also:
            g = finals(ds, cell, other)["final"]
            name = other.split("/")[-1]
            row[f"{name}_final_mean"] = float(np.nanmean(g)) if np.isfinite(g).any() else np.nan
            row[f"{name}_final_per_seed"] = _seeds_text(g, 1)
        rows.append(row)
    return pd.DataFrame(rows)


def _first_text(first: str, n: int) -> str:
    """When the seeds first reached ``REACH``, from a ``FIRST_COLUMN`` text."""
    steps = [float(w) for w in first.split() if w != "never"]
    if not steps:
        return f"never reached {REACH:g}"
    low, high = min(steps), max(steps)
    span = millions(low) if low == high else f"{low / 1e6:.1f}–{millions(high)}"
    return f"reached {REACH:g} at {span}" + ("" if len(steps) == n else f" ({len(steps)} of {n} seeds)")


def _grid_key(column: str, value: Any) -> str:
    if column == "prior":
        return prior_name(value)
    if column == "algo":
        return algo_name(value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def grid_view(
    table: pd.DataFrame, rows: Sequence[str] = ("prior", "sigma_h"), column: str = "beta"
) -> pd.DataFrame:
    """:func:`curve_table` as the paper lays out a grid (Fig. 6: a row per prior and σ_h, a
    column per β): each entry the final mean with its 95% interval and when the seeds first
    reached 0.8; "training" with how far where runs still train."""
    entries: dict[tuple, dict[Any, list[str]]] = {}
    for _, r in table.iterrows():
        gone = str(r["missing_seeds"]).split() if isinstance(r["missing_seeds"], str) else []
        missing = f"; seed{'s' * (len(gone) > 1)} {', '.join(gone)} missing" if gone else ""
        if r["n_running"]:
            text = f"training ({r['n'] - r['n_running']} of {r['n']} done{missing})"
        else:
            spread = f"[{r['final_low']:.2f}, {r['final_high']:.2f}]" if r["n"] > 1 else f"(n = {r['n']})"
            first = _first_text(r[FIRST_COLUMN], r["n"])
            text = f"{r['final_mean']:.2f} {spread}; {first}{missing}"
        entries.setdefault(tuple(r[k] for k in rows), {}).setdefault(r[column], []).append(text)
    columns = sorted({c for e in entries.values() for c in e})
    out = []
    for key, by_col in entries.items():
        row = {k: _grid_key(k, v) for k, v in zip(rows, key, strict=True)}
        row.update({describe(column, c): "; ".join(by_col.get(c, ["—"])) for c in columns})
        out.append(row)
    return pd.DataFrame(out).rename(columns={"sigma_h": "σ_h"})


def improvements(ds: Dataset, cells: Sequence[Cell], reference: str = "lwh") -> pd.DataFrame:
    """P(X > Y) on final success for every cell X of ``reference`` and every other cell Y of
    its experiment with the same prior or none (A3C): ``prior, x, y, p, low, high, n_x, n_y``."""
    values = {id(c): finals(ds, c, SUCCESS)["final"] for c in cells}
    rows = []
    for x in cells:
        if x.config["algo"] != reference:
            continue
        group = [
            c
            for c in cells
            if c.config["prior"] in (x.config["prior"], "none")
            and c.config["experiment"] == x.config["experiment"]
        ]
        labels = dict(
            zip(map(id, group), distinguish([(c.config, c.variant) for c in group], ["algo"]), strict=True)
        )
        for y in group:
            if y.config["algo"] == reference:
                continue
            vx, vy = values[id(x)], values[id(y)]
            low, high = stats.probability_of_improvement_ci(vx, vy)
            rows.append(
                {
                    "prior": prior_name(x.config["prior"]),
                    "x": labels[id(x)],
                    "y": labels[id(y)] + (" (partial)" if y.n_running else ""),
                    "p": stats.probability_of_improvement(vx, vy),
                    "low": low,
                    "high": high,
                    "n_x": len(vx),
                    "n_y": len(vy),
                }
            )
    return pd.DataFrame(rows, columns=["prior", "x", "y", "p", "low", "high", "n_x", "n_y"])


def paper_layout(table: pd.DataFrame, cells: Sequence[Cell]) -> pd.DataFrame:
    """Table I's layout: a row per prior, per configuration (algorithm, and whatever else
    tells two of one algorithm apart) our value beside the paper's. Ours is the statistic the
    paper reports: the final policy, POfD's maximum during training. A3C (no prior) is in
    every row."""
    columns: dict[tuple, list[int]] = {}
    items = {}
    for i, cell in enumerate(cells):
        config = {k: v for k, v in cell.config.items() if k != "prior"}
        key = (*map(str, config.values()), *sorted(without_prior(cell.variant).items()))
        columns.setdefault(key, []).append(i)
        items[key] = (config, without_prior(cell.variant))
    names = dict(zip(columns, distinguish(list(items.values()), ["algo"]), strict=True))
    priors = [p for p in dict.fromkeys(c.config["prior"] for c in cells) if p != "none"] or ["none"]
    out = []
    for prior in priors:
        row = {"prior": prior_name(prior)}
        for key, idx in columns.items():
            hit = [i for i in idx if cells[i].config["prior"] in (prior, "none")]
            name = names[key]
            if not hit:
                row[name], row[f"{name}: paper"] = "", ""
                continue
            r = table.iloc[hit[0]]
            use_best = r["paper_statistic"] == "max"
            row[name] = _entry(r, "best" if use_best else "final")
            row[f"{name}: paper"] = (
                "" if np.isnan(r["paper"]) else f"{r['paper']:.2f}" + (" (max)" if use_best else "")
            )
        out.append(row)
    return pd.DataFrame(out)


def _entry(r: pd.Series, which: str) -> str:
    if r["n"] == 0:
        return "no run averaged" + (f" ({r['not_averaged']})" if r["not_averaged"] else "")
    text = f"{r[f'{which}_mean']:.2f}"
    if np.isfinite(r[f"{which}_low"]):
        text += f" [{r[f'{which}_low']:.2f}, {r[f'{which}_high']:.2f}]"
    if which == "best":
        text += " (max)"
    notes = []
    if r["partial"]:
        notes.append(f"partial: {sci(r['steps_reached'])} of {sci(r['budget'])} steps")
    if r["missing_seeds"]:
        notes.append(f"n={r['n']}")
    return text + (f" ({'; '.join(notes)})" if notes else "")


# -- Table II ---------------------------------------------------------------------------------------


def _same(logged: str, paper: object) -> bool:
    if isinstance(paper, bool):
        return logged.strip().lower() == str(paper).lower()
    try:
        return bool(np.isclose(float(logged), float(paper), rtol=1e-9, atol=0.0))  # type: ignore[arg-type]
    except ValueError:
        return logged == str(paper)


def table2(ds: Dataset, run_ids: Sequence[str]) -> pd.DataFrame:
    """The hyperparameters logged by ``run_ids`` beside Table II (and SPEC section 4):
    ``hyperparameter, param, paper, source, logged, runs, match`` where ``logged`` lists each
    value with its number of runs and ``match`` is "yes", "DIFFERS" or "not logged". A run
    that lacks a setting added later (``lwh.identity.neutral_values``) ran at its neutral value,
    and counts so ("1.0 (3 runs, 2 from before the setting)"), if its algorithm declares it
    (``lwh.identity.neutral_values_of``)."""
    p = ds.params[ds.params["run_id"].isin(run_ids)]
    algos = ds.runs.set_index("run_id")["algo"]
    neutral = neutral_text()
    declared = {a: neutral_values_of(a) for a in set(algos.reindex(list(run_ids)).dropna())}
    rows = []
    for h in TABLE_II:
        mine = p[p["key"] == h.param]
        values = Counter(mine["value"])
        lacking = [r for r in set(run_ids) - set(mine["run_id"]) if h.param in declared.get(algos.get(r), {})]
        for r in lacking:  # each algorithm's own neutral value, as MLflow would hold it
            values[str(declared[algos[r]][h.param])] += 1
        implied = len(lacking)
        n = sum(values.values())
        if not values:
            match = "not logged"
        elif all(_same(v, h.value) for v in values):
            match = "yes" if n == len(run_ids) else f"yes ({len(run_ids) - n} runs lack it)"
        else:
            match = "DIFFERS"
        rows.append(
            {
                "hyperparameter": h.name,
                "param": h.param,
                "paper": _fmt(h.value),
                "source": h.source,
                "logged": ", ".join(
                    _count(v, c, implied, neutral.get(h.param)) for v, c in sorted(values.items())
                ),
                "runs": n,
                "match": match,
            }
        )
    return pd.DataFrame(rows)


def _count(value: str, runs: int, implied: int, neutral: str | None) -> str:
    """``"1.0 (12 runs)"``, saying how many ran before the setting existed."""
    before = f", {implied} from before the setting" if implied and value == neutral else ""
    return f"{value} ({runs} runs{before})"


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float) and (abs(v) < 1e-2 or abs(v) >= 1e5):
        return f"{v:.1e}".replace("e-0", "e-").replace("e+0", "e")
    if isinstance(v, int) and v >= 100_000:
        return f"{v:.1e}".replace("e+0", "e")
    return str(v)


def failed_lines(cells: Sequence[Cell]) -> list[str]:
    """One line per run that is not averaged in, and per missing seed."""
    lines = []
    for c in cells:
        for _, r in c.excluded.iterrows():
            lines.append(f"- {c.label}: run {r['run_id']} (seed {r['seed']}, {r['status']}): {r['reason']}")
        if c.missing_seeds:
            lines.append(f"- {c.label}: no run for seed(s) {', '.join(map(str, c.missing_seeds))}")
        running = c.runs[c.runs["status"] != "FINISHED"]
        for _, r in running.iterrows():
            lines.append(
                f"- {c.label}: run {r['run_id']} (seed {r['seed']}) is {r['status']}: drawn as far as it got"
            )
    return lines
