"""The paper's artifacts, each from a :class:`~analysis.load.Dataset` into a folder: tables
(markdown, LaTeX, CSV), figures (PNG, PDF), their provenance and an HTML fragment for the
report (:mod:`analysis.report`)."""

from __future__ import annotations

import html
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import pandas as pd

from analysis import figures, paper, plots, provenance, render, tables
from analysis.cells import Cell, make_cells, select
from analysis.load import AnalysisError, Dataset

#: The MLflow experiment each artifact reads unless --experiment says otherwise (the
#: experiments/ presets write there).
DEFAULT_EXPERIMENT = {
    "table1": "table1",
    "table2": "table1",
    "fig4": "table1",
    "fig5": "table1",
    "fig6": "fig6",
    "fig7": "fig7",
    "fig8": "fig8",
    "fig9": "table1",
}
TITLES = {
    "table1": "Table I: success rates of the final policies (sparse reward)",
    "table2": "Table II: hyperparameters of LwH, logged against the paper's",
    "fig4": "Fig. 4: success rate against env steps, per prior",
    "fig5": "Fig. 5: trajectories and speed of learned LwH policies",
    "fig6": "Fig. 6: LwH for σ_h × β",
    "fig7": "Fig. 7: LwH without prior decay (β = 0)",
    "fig8": "Fig. 8: dense reward, success rate and expected return",
    "fig9": "Fig. 9: the environment",
}


@dataclass
class Options:
    formats: Sequence[str] = ("png", "pdf")
    finished_only: bool = False
    algo: str = "lwh"
    final_evaluations: pd.DataFrame | None = None
    dpi: int = 130


@dataclass
class Output:
    """What one artifact wrote."""

    name: str
    files: list[Path] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    html: str = ""
    text: str = ""


_CELLS: dict[tuple[int, bool], tuple[Dataset, list[Cell]]] = {}


def _cells(ds: Dataset, options: Options, keep: Callable[[dict[str, Any]], bool] | None = None) -> list[Cell]:
    """The cells of ``ds`` whose config ``keep`` accepts (grouped once per dataset)."""
    key = (id(ds), options.finished_only)
    if key not in _CELLS or _CELLS[key][0] is not ds:
        _CELLS.clear()
        _CELLS[key] = (ds, make_cells(ds, options.finished_only))
    return select(_CELLS[key][1], keep or (lambda _: True))


def _need(cells: Sequence[Cell], name: str, ds: Dataset, what: str) -> None:
    if not any(c.n for c in cells):
        where = ds.source.get("export") or ds.source.get("tracking_uri", "?")
        raise AnalysisError(
            f"{name}: no {what} in experiment(s) {', '.join(ds.experiments) or '(none)'} of {where}"
        )


def save_figure(fig: plt.Figure, out: Path, name: str, options: Options, caption: str) -> list[Path]:
    """``out/name.<format>`` for each format, the caption in the files' metadata."""
    paths = []
    for fmt in options.formats:
        path = out / f"{name}.{fmt}"
        meta = {"Description": caption, "Software": "lwh analysis"} if fmt == "png" else {"Subject": caption}
        fig.savefig(path, dpi=options.dpi, metadata=meta)
        # The layout is done: the next format keeps it instead of computing it again.
        fig.set_layout_engine("none")
        paths.append(path)
    plt.close(fig)
    return paths


def _figure_html(name: str, caption: str, files: Sequence[Path]) -> str:
    png = next((f for f in files if f.suffix == ".png"), None)
    links = " ".join(f'<a href="{f.name}">{f.suffix[1:].upper()}</a>' for f in files)
    img = f'<img src="{png.name}" alt="{html.escape(TITLES[name])}">' if png else ""
    return f"{img}<p class='files'>{links}</p><p class='caption'>{html.escape(caption)}</p>"


def _curve_figure(name: str, ds: Dataset, cells: list[Cell], out: Path, options: Options) -> Output:
    rec = provenance.record(name, ds, cells, reward=sorted({c.config["reward"] for c in cells}))
    caption = provenance.caption(rec)
    footer = caption
    if name == "fig4":
        fig, _ = plots.plot_fig4(figures.fig4(ds, cells), footer)
    elif name == "fig6":
        panels, ncols = figures.fig6(ds, cells)
        fig, _ = plots.plot_fig6(panels, ncols, footer)
    elif name == "fig7":
        fig, _ = plots.plot_fig7(figures.fig7(ds, cells), footer)
    else:
        panels, ncols = figures.fig8(ds, cells)
        fig, _ = plots.plot_fig8(panels, ncols, footer)
    files = save_figure(fig, out, name, options, caption)
    table = tables.curve_table(ds, cells, also=[figures.RETURN] if name == "fig8" else [])
    view = _curve_view(table)
    md = f"# {TITLES[name]}: the curves in numbers\n\n{CURVE_INTRO}\n\n"
    if name == "fig6":
        md += f"As the paper's grid:\n\n{render.markdown(tables.grid_view(table))}\n\nPer curve:\n\n"
    md += f"{render.markdown(view)}\n"
    md += f"\nProvenance: {caption}\n"
    files += [out / f"{name}_cells.md", out / f"{name}_cells.csv"]
    files[-2].write_text(md)
    table.to_csv(files[-1], index=False)
    frag = _figure_html(name, caption, files) + (
        f"<details><summary>The curves in numbers</summary><p>{html.escape(CURVE_INTRO)}</p>"
        + view.to_html(index=False, na_rep="", float_format="{:.3f}".format)
        + "</details>"
    )
    return Output(name, files, rec, frag, render.markdown(view))


CURVE_INTRO = (
    "Per curve: the success rate's final (last evaluation) and best values per seed, the mean with "
    "its 95% percentile bootstrap interval, the mean curve's peak (up to the least advanced seed's "
    "last point) and its step, and the first evaluation at which each seed reached 0.8. 'Steps "
    "reached' is how far the least advanced seed got; the finals of runs still training are their "
    "latest evaluations."
)
_CURVE_TABLE = {
    "cell": "curve",
    "n": "n",
    "n_running": "of them training",
    "steps_reached": "steps reached",
    "final_mean": "final, mean",
    "final_low": "final, 95% low",
    "final_high": "final, 95% high",
    "final_per_seed": "final per seed",
    "best_mean": "best, mean",
    "best_per_seed": "best per seed",
    "peak_of_mean": "peak of the mean",
    "peak_step": "at step",
    tables.REACHED_COLUMN: f"reached {tables.REACH:g}",
    tables.FIRST_COLUMN: f"first at {tables.REACH:g}, per seed",
    "return_final_mean": "return, final mean",
    "return_final_per_seed": "return, final per seed",
}


def _curve_view(t: pd.DataFrame) -> pd.DataFrame:
    view = t[[c for c in _CURVE_TABLE if c in t.columns]].rename(columns=_CURVE_TABLE)
    for col in ("steps reached", "at step"):
        view[col] = [tables.millions(v) for v in view[col]]
    col = _CURVE_TABLE[tables.FIRST_COLUMN]
    view[col] = [
        " ".join(w if w == "never" else tables.millions(float(w)) for w in v.split()) for v in view[col]
    ]
    return view


def fig4(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options)
    _need(cells, "fig4", ds, "runs")
    return _curve_figure("fig4", ds, cells, out, options)


def fig6(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options, lambda c: c["algo"] == options.algo and c["beta"] > 0)
    _need(cells, "fig6", ds, f"{options.algo} runs with prior decay (β > 0)")
    return _curve_figure("fig6", ds, cells, out, options)


def fig7(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options, lambda c: c["algo"] == options.algo and c["beta"] == 0)
    _need(cells, "fig7", ds, f"{options.algo} runs without prior decay (β = 0)")
    return _curve_figure("fig7", ds, cells, out, options)


def fig8(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options)
    _need(cells, "fig8", ds, "runs")
    return _curve_figure("fig8", ds, cells, out, options)


def fig5(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options, lambda c: c["algo"] == options.algo)
    _need(cells, "fig5", ds, f"{options.algo} runs")
    flights, used = figures.fig5(ds, cells, options.algo)
    picked = [c for c in cells if set(c.run_ids) & set(used)]
    rec = provenance.record("fig5", ds, picked, flights=[{"run_id": r} for r in used])
    caption = "trajectories of runs " + ", ".join(r[:8] for r in used) + " · " + provenance.caption(rec)
    fig, _ = plots.plot_fig5(flights, caption)
    files = save_figure(fig, out, "fig5", options, caption)
    return Output("fig5", files, rec, _figure_html("fig5", caption, files))


def fig9(ds: Dataset, out: Path, options: Options) -> Output:
    scenario, nav, what = figures.fig9(ds)
    cells = _cells(ds, options)
    rec = provenance.record("fig9", ds, cells, environment=what)
    caption = (
        f"env={what['env']}{' ' + str(what['overrides']) if what['overrides'] else ''}, "
        f"evaluation task 0 of eval.seed {what['eval_seed']} "
        f"· {ds.source.get('export') or ds.source.get('tracking_uri', 'no runs: the default env')}"
    )
    fig, _ = plots.plot_fig9(scenario, nav, caption)
    files = save_figure(fig, out, "fig9", options, caption)
    return Output("fig9", files, rec, _figure_html("fig9", caption, files))


# -- tables ------------------------------------------------------------------------------------------

_CELL_TABLE = {
    "label": "cell",
    "experiment": "experiment",
    "n": "n",
    "seeds": "seeds",
    "steps_reached": "steps reached",
    "final_mean": "final, mean",
    "final_iqm": "final, IQM",
    "final_low": "final, 95% low",
    "final_high": "final, 95% high",
    "final_per_seed": "final per seed",
    "best_mean": "best, mean",
    "best_low": "best, 95% low",
    "best_high": "best, 95% high",
    "best_per_seed": "best per seed",
    "paper": "paper",
    "paper_statistic": "paper's statistic",
}


def _cell_view(t: pd.DataFrame) -> pd.DataFrame:
    view = t[list(_CELL_TABLE)].rename(columns=_CELL_TABLE)
    if t["final_more_tasks_per_seed"].astype(bool).any():
        view.insert(10, "final policy on more tasks, per seed", t["final_more_tasks_per_seed"])
    view["steps reached"] = [tables.sci(v) for v in view["steps reached"]]
    return view


def _write_table(out: Path, name: str, md: str, tex: str, csv: pd.DataFrame) -> list[Path]:
    paths = [out / f"{name}.md", out / f"{name}.tex", out / f"{name}.csv"]
    paths[0].write_text(md)
    paths[1].write_text(tex)
    csv.to_csv(paths[2], index=False)
    return paths


def table1(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options)
    _need(cells, "table1", ds, "runs")
    t = tables.table1(ds, cells, options.final_evaluations)
    layout = tables.paper_layout(t, cells)
    cell_view = _cell_view(t)
    better = tables.improvements(ds, cells)
    notes = tables.failed_lines(cells)
    rec = provenance.record("table1", ds, cells)
    caption = provenance.caption(rec)
    intro = (
        "Ours: the statistic the paper reports (the final policy's success rate, its last evaluation; "
        "POfD's maximum during training), the mean over seeds with its 95% percentile bootstrap interval "
        "in brackets. 'partial': runs still training, as far as they got."
    )
    md = [f"# {TITLES['table1']}", "", intro, "", render.markdown(layout), "", "## Per cell", ""]
    md += [render.markdown(cell_view), ""]
    if len(better):
        md += ["## Probability of improvement (final success, over seed pairs)", ""]
        md += [render.markdown(better), ""]
    md += ["## Runs not averaged, missing seeds, runs still training", ""]
    md += notes or ["none"]
    md += ["", f"Provenance: {caption}", ""]
    tex = render.latex(layout, f"{TITLES['table1']}. {intro} {caption}", "tab:table1")
    files = _write_table(out, "table1", "\n".join(md), tex, t)
    frag = (
        layout.to_html(index=False, na_rep="")
        + "<h3>Per cell</h3>"
        + cell_view.to_html(index=False, na_rep="", float_format="{:.3f}".format)
        + ("<h3>Probability of improvement</h3>" + better.to_html(index=False, float_format="{:.3f}".format))
        * bool(len(better))
        + "<h3>Not averaged, missing, still training</h3><ul>"
        + "".join(f"<li>{html.escape(n[2:])}</li>" for n in notes)
        + "</ul>"
        + "<p class='files'>"
        + " ".join(f'<a href="{f.name}">{f.suffix[1:]}</a>' for f in files)
        + "</p>"
        + f"<p class='caption'>{html.escape(caption)}</p>"
    )
    return Output(
        "table1", files, rec, frag, render.markdown(layout) + ("\n" + "\n".join(notes) if notes else "")
    )


def table2(ds: Dataset, out: Path, options: Options) -> Output:
    cells = _cells(ds, options, lambda c: c["algo"] == options.algo)
    _need(cells, "table2", ds, f"{options.algo} runs")
    run_ids = [r for c in cells for r in c.run_ids]
    t = tables.table2(ds, run_ids)
    rec = provenance.record("table2", ds, cells)
    caption = provenance.caption(rec)
    flagged = t[t["match"] == "DIFFERS"]
    intro = (
        f"Values logged by the {len(run_ids)} {paper.algo_name(options.algo)} runs averaged in the tables "
        f"and figures, beside the paper's Table II and the settings SPEC.md fixes (a run from before "
        f"a setting existed ran at, and counts at, its neutral value); "
        f"{len(flagged)} differ{'s' if len(flagged) == 1 else ''}."
    )
    md = f"# {TITLES['table2']}\n\n{intro}\n\n{render.markdown(t)}\n\nProvenance: {caption}\n"
    view = t.drop(columns=["runs"])
    tex = render.latex(view, f"{TITLES['table2']}. {intro} {caption}", "tab:table2")
    files = _write_table(out, "table2", md, tex, t)
    frag = (
        f"<p>{html.escape(intro)}</p>"
        + t.to_html(index=False)
        + f"<p class='caption'>{html.escape(caption)}</p>"
    )
    return Output("table2", files, rec, frag, render.markdown(t))


ARTIFACTS: dict[str, Callable[[Dataset, Path, Options], Output]] = {
    "table1": table1,
    "table2": table2,
    "fig4": fig4,
    "fig5": fig5,
    "fig6": fig6,
    "fig7": fig7,
    "fig8": fig8,
    "fig9": fig9,
}


def make(name: str, ds: Dataset, out: Path, options: Options) -> Output:
    """Make artifact ``name`` from ``ds`` into ``out`` and record its provenance there."""
    out.mkdir(parents=True, exist_ok=True)
    result = ARTIFACTS[name](ds, out, options)
    result.files.append(provenance.write(out, [result.provenance]))
    return result


def final_evaluations(paths: Sequence[Path]) -> pd.DataFrame | None:
    """``run_id, final_success`` from CSVs of final-policy evaluations (docs/results/*_final.csv)."""
    if not paths:
        return None
    frame = pd.concat([pd.read_csv(p, dtype={"run_id": str}) for p in paths], ignore_index=True)
    if not {"run_id", "final_success"} <= set(frame.columns):
        raise AnalysisError(f"{', '.join(map(str, paths))}: need columns run_id, final_success")
    return (
        frame[["run_id", "final_success"]]
        .astype({"final_success": float})
        .drop_duplicates("run_id", keep="last")
    )
