"""``python -m analysis tuning``: each Optuna study of the given experiments (their parent
runs in MLflow; ``hydra/sweeper=optuna``), from its own storage: the optimisation history and
the parameter importances (Optuna's own plots, matplotlib backend), and a table of the
studies (trials by state, the best value and its settings, and those as the overrides that
retrain them) as Markdown and CSV."""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.load import AnalysisError
from lwh.tracking.runs import iter_runs
from lwh.tracking.tags import STUDY_ROLE_TAG, STUDY_TAG


@dataclass(frozen=True)
class StudyRecord:
    """A study's parent run: its experiment, name and storage."""

    experiment: str
    name: str
    storage: str
    objective: str


def studies_in_export(ds: Any, storage: str | None = None) -> list[StudyRecord]:
    """The studies whose parent runs an export (``analysis.export``) holds."""
    tags = ds.tags.pivot_table(index="run_id", columns="key", values="value", aggfunc="first")
    params = ds.params.pivot_table(index="run_id", columns="key", values="value", aggfunc="first")
    experiment = ds.runs.set_index("run_id")["experiment"]
    found = []
    for run_id, row in tags.iterrows():
        if row.get(STUDY_ROLE_TAG) != "parent":
            continue
        p = params.loc[run_id] if run_id in params.index else {}
        where = storage or str(p.get("storage", ""))
        found.append(
            StudyRecord(str(experiment[run_id]), str(row[STUDY_TAG]), where, str(p.get("objective", "")))
        )
    return sorted(found, key=lambda s: (s.experiment, s.name))


def studies(uri: str, experiments: Sequence[str], storage: str | None = None) -> list[StudyRecord]:
    """The studies whose parent runs are in ``experiments`` (``storage`` overrides where
    each parent says its study is stored)."""
    found = []
    for r in iter_runs(uri, list(experiments), tags={STUDY_ROLE_TAG: "parent"}):
        found.append(
            StudyRecord(
                r.experiment,
                r.tags[STUDY_TAG],
                storage or r.params.get("storage", ""),
                r.params.get("objective", ""),
            )
        )
    return sorted(found, key=lambda s: (s.experiment, s.name))


def best_overrides(params: dict[str, Any]) -> str:
    """A trial's settings as Hydra overrides (``algo.lambda_1=0.0056 ...``), at full
    precision."""
    return " ".join(f"{key}={value}" for key, value in params.items())  # str(float) is its repr


def _save(fig: Any, out: Path, stem: str, formats: Sequence[str]) -> list[Path]:
    files = []
    for fmt in formats:
        path = out / f"{stem}.{fmt}"
        fig.savefig(path, bbox_inches="tight")
        files.append(path)
    return files


def tuning(
    uri: str | None,
    experiments: Sequence[str],
    out: Path,
    formats: Sequence[str],
    storage: str | None = None,
    found: list[StudyRecord] | None = None,
) -> list[Path]:
    """Write the plots and the table into ``out`` for the studies of ``experiments`` in the
    store at ``uri`` (or the ``found`` ones, read from an export); the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    import optuna.visualization.matplotlib as ovm
    from optuna.trial import TrialState

    if found is None:
        assert uri is not None
        found = studies(uri, experiments, storage)
    if not found:
        raise AnalysisError(
            f"no Optuna study in {', '.join(experiments) or 'the data'} (hydra/sweeper=optuna makes them)"
        )
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    files: list[Path] = []
    rows = []
    for rec in found:
        study = optuna.load_study(study_name=rec.name, storage=rec.storage)
        trials = study.get_trials(deepcopy=False)
        count = {
            s: sum(t.state == s for t in trials)
            for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
        }
        complete = count[TrialState.COMPLETE]
        values = {t.value for t in trials if t.state == TrialState.COMPLETE}
        # A study whose complete trials all scored alike has ranked nothing: no best to retrain.
        best = study.best_trial if len(values) > 1 or complete == 1 else None
        rows.append(
            {
                "experiment": rec.experiment,
                "study": rec.name,
                "objective": rec.objective,
                "complete": complete,
                "pruned": count[TrialState.PRUNED],
                "failed": count[TrialState.FAIL],
                "best_trial": best.number if best else None,
                "best_value": best.value if best else None,
                "tied_value": next(iter(values)) if complete > 1 and best is None else None,
                "best_params": json.dumps(best.params) if best else "",
                "retrain_with": best_overrides(best.params) if best else "",
            }
        )
        if not complete:
            continue
        with warnings.catch_warnings():  # Optuna marks its matplotlib plots experimental
            warnings.simplefilter("ignore")
            ax = ovm.plot_optimization_history(study)
            files += _save(ax.figure, out, f"{rec.name}_history", formats)
            plt.close(ax.figure)
            if len(values) > 1:
                ax = ovm.plot_param_importances(study)
                files += _save(ax.figure, out, f"{rec.name}_importances", formats)
                plt.close(ax.figure)
    table = pd.DataFrame(rows)
    table.to_csv(out / "tuning.csv", index=False)
    md = [
        "| study | objective | complete | pruned | failed | best trial | best value | best settings |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        value = f"{r['best_value']:.3f}" if r["best_value"] is not None else "-"
        settings = f"`{r['best_params']}`" if r["best_params"] else "-"
        md.append(
            f"| {r['study']} | {r['objective']} | {r['complete']} | {r['pruned']} | {r['failed']} | "
            f"{r['best_trial'] if r['best_trial'] is not None else '-'} | {value} | {settings} |"
        )
    md += ["", "The best settings as overrides, to retrain them (`+experiment=table1_tuned`):", ""]
    for r in rows:
        if r["retrain_with"]:
            md.append(f"- {r['study']}: `{r['retrain_with']}`")
        elif r["tied_value"] is not None:
            md.append(
                f"- {r['study']}: none: its {r['complete']} complete trials all scored "
                f"{r['tied_value']:.3f}, so it ranked no setting above another"
            )
    (out / "tuning.md").write_text("\n".join(md) + "\n")
    return [*files, out / "tuning.csv", out / "tuning.md"]
