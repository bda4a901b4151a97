"""Export: a :class:`~analysis.load.Dataset` to one compact file, and back.

The file is a zip archive of CSV tables (any tool reads it: ``unzip -p FILE runs.csv``), so
that every artifact can be rebuilt without the MLflow store (``--from FILE [FILE ...]``: a
grid trained over several sessions or machines is several exports, read as one):

=====================  ===========================================================================
``runs.csv``           one row per run: ``analysis.load.RUN_COLUMNS`` (config, status, commit)
``params.csv``         every logged param, long: ``run_id, key, value``
``tags.csv``           every tag, long: ``run_id, key, value``
``metrics.csv``        ``run_id, metric, step, value``: the metric histories exported
``trajectories.csv``   ``run_id, episode, t, x, y, speed_mps, success``: the first episodes of each
                       run's final evaluation (Fig. 5), x and y rounded to 1 cm, speed to 1 mm/s
``provenance.json``    the source store, experiments, metric prefixes, when and by which commit
=====================  ===========================================================================

CSV rather than parquet: pyarrow is not a dependency of this project (only of MLflow), and
the compressed CSV of Table I's 27 runs is a few hundred kB.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from analysis.load import (
    TRAJECTORY_COLUMNS,
    AnalysisError,
    Dataset,
    coerce_metrics,
    coerce_runs,
)
from analysis.provenance import analysis_commit
from lwh.tracking.tags import COPIED_FROM_TAG

FORMAT = "lwh-analysis-export/1"
TABLES = ["runs", "params", "tags", "metrics", "trajectories"]


def export(ds: Dataset, path: Path, episodes: int = 4) -> dict[str, int]:
    """Write ``ds`` to ``path`` (a zip); trajectories: the first ``episodes`` of each run
    (0: none). Returns the number of rows per table."""
    traj = ds.trajectories_of(list(ds.runs["run_id"]))
    traj = traj[traj["episode"] < episodes].copy() if episodes > 0 else traj.iloc[:0].copy()
    traj["x"] = traj["x"].round(2)
    traj["y"] = traj["y"].round(2)
    traj["speed_mps"] = traj["speed_mps"].round(3)
    tables = {
        "runs": ds.runs,
        "params": ds.params,
        "tags": ds.tags,
        "metrics": ds.metrics,
        "trajectories": traj[TRAJECTORY_COLUMNS],
    }
    meta = {
        "format": FORMAT,
        "source": ds.source,
        "exported_with": f"analysis {analysis_commit()}",
        "exported_at": pd.Timestamp.now(tz="UTC").isoformat(timespec="seconds"),
        "experiments": ds.experiments,
        "rows": {k: len(v) for k, v in tables.items()},
        "trajectory_episodes": episodes,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        for name, df in tables.items():
            z.writestr(f"{name}.csv", df.to_csv(index=False))  # repr floats: an exact round trip
        z.writestr("provenance.json", json.dumps(meta, indent=1) + "\n")
    tmp.replace(path)
    return meta["rows"]


def read_export(path: Path, experiments: Sequence[str] | None = None) -> Dataset:
    """A :class:`Dataset` from an export, optionally only ``experiments`` (one the file lacks
    raises :class:`~analysis.load.UnknownExperimentError`)."""

    if not path.is_file():
        raise FileNotFoundError(f"no export at {path}")
    try:
        with zipfile.ZipFile(path) as z:
            meta = json.loads(z.read("provenance.json"))
            raw = {name: z.read(f"{name}.csv") for name in TABLES}
    except (zipfile.BadZipFile, KeyError) as err:
        raise AnalysisError(f"{path} is not an analysis export ({err})") from None
    text = {"run_id": str, "key": str, "value": str}
    runs = coerce_runs(pd.read_csv(io.BytesIO(raw["runs"]), dtype=str, keep_default_na=False))
    params = pd.read_csv(io.BytesIO(raw["params"]), dtype=text, keep_default_na=False)
    tags = pd.read_csv(io.BytesIO(raw["tags"]), dtype=text, keep_default_na=False)
    metrics = coerce_metrics(pd.read_csv(io.BytesIO(raw["metrics"]), dtype={"run_id": str, "metric": str}))
    traj = pd.read_csv(io.BytesIO(raw["trajectories"]), dtype={"run_id": str})
    traj["success"] = traj["success"].astype(str).str.lower().eq("true")
    source = {**meta["source"], "export": str(path), "exported_at": meta["exported_at"]}
    return _only(Dataset(runs, params, tags, metrics, source, traj), experiments, str(path))


def read_exports(paths: Sequence[Path], experiments: Sequence[str] | None = None) -> Dataset:
    """Several exports read as one :class:`Dataset` (see :func:`read_export`).

    A run found in more than one file (an experiment exported again as it grew) is taken
    from the file exported last, and a run restored into another store and exported again
    (its ``lwh.copied_from`` names the original) replaces the original of the same
    experiment; ``experiments`` may come from any of the files.
    """

    if len(paths) == 1:
        return read_export(paths[0], experiments)
    parts = sorted((read_export(p) for p in paths), key=lambda d: str(d.source.get("exported_at", "")))
    taken: set[str] = set()
    keep: list[Dataset] = []
    for ds in reversed(parts):  # the newest export first: its copy of a run wins
        ids = [r for r in ds.runs["run_id"] if r not in taken]
        taken.update(ids)
        keep.append(ds.subset(ids))
    keep.reverse()

    def cat(name: str) -> pd.DataFrame:
        return pd.concat([getattr(d, name) for d in keep], ignore_index=True)

    source = {
        "export": ", ".join(str(p) for p in paths),
        "exported_at": max(str(d.source.get("exported_at", "")) for d in parts),
        "tracking_uri": ", ".join(sorted({str(d.source.get("tracking_uri", "?")) for d in parts})),
    }
    ds = Dataset(cat("runs"), cat("params"), cat("tags"), cat("metrics"), source, cat("trajectories"))
    return _only(_without_copied_originals(ds), experiments, source["export"])


def _without_copied_originals(ds: Dataset) -> Dataset:
    """``ds`` without the runs that another run of the same experiment is a copy of: a run
    restored from an export into a new store (``experiments adopt --from-export``,
    ``lwh.copied_from`` = ``export:<file>#<run id>``) is exported again under a new id, and an
    older export read beside the newer one must not count it twice."""
    copies = ds.tags[ds.tags["key"] == COPIED_FROM_TAG]
    if copies.empty:
        return ds
    experiment = dict(zip(ds.runs["run_id"], ds.runs["experiment"], strict=True))
    originals = set()
    for rid, value in zip(copies["run_id"], copies["value"], strict=True):
        original = value.rsplit("#", 1)[-1] if value.startswith("export:") else value.rsplit("/", 1)[-1]
        if original != rid and original in experiment and experiment[original] == experiment.get(rid):
            originals.add(original)
    if not originals:
        return ds
    return ds.subset(r for r in ds.runs["run_id"] if r not in originals)


def _only(ds: Dataset, experiments: Sequence[str] | None, where: str) -> Dataset:
    """``ds`` restricted to ``experiments`` (all if None); one it lacks raises
    :class:`~analysis.load.UnknownExperimentError` naming ``where``."""
    from analysis.load import UnknownExperimentError

    if not experiments:
        return ds
    missing = [e for e in experiments if e not in ds.experiments]
    if missing:
        raise UnknownExperimentError(missing, ds.experiments, where)
    return ds.subset(ds.runs.loc[ds.runs["experiment"].isin(experiments), "run_id"])
