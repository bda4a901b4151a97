"""Provenance: what every output was made from (experiments, runs and seeds per cell, code
commits, budget, source), as a dict for ``provenance.json`` and a short caption."""

from __future__ import annotations

import json
import subprocess
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from analysis import stats
from analysis.cells import Cell
from analysis.load import MISSING, Dataset
from lwh.machine import MACHINES_SEP, machines_in  # noqa: F401
from lwh.tracking.tags import MACHINE_TAG, RESUMED_ON_TAG

STATISTICS = {
    "interval": f"percentile bootstrap {stats.CONFIDENCE:.0%} interval of the mean over seeds",
    "resamples": stats.N_RESAMPLES,
    "bootstrap_seed": stats.SEED,
    "iqm": "mean of the middle 50% of seeds (floor(S/4) dropped at each end; the mean for S < 4)",
    "final": "last logged evaluation of each run",
    "best": "maximum evaluation during training",
    "grid": "each step snapped to the nearest multiple of eval.every; gaps forward-filled, "
    "never past a run's last step",
}


def _jsonable(v: Any) -> Any:
    if v is None or (not isinstance(v, str) and pd.isna(v)):
        return None
    if hasattr(v, "item"):
        return v.item()
    return v


def analysis_commit() -> str:
    """The commit of the analysis code itself, "+changes" if analysis/ differs from it, or
    "unknown" outside a git checkout."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=10)
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "--short=7", "HEAD")
        changed = git("status", "--porcelain", "--", str(here))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (commit or "unknown") + ("+changes" if changed else "")


def _run_record(r: pd.Series, last: dict[str, int], reason: str | None = None) -> dict[str, Any]:
    rec = {
        "run_id": r["run_id"],
        "seed": _jsonable(r["seed"]),
        "status": r["status"],
        "last_eval_step": last.get(r["run_id"]),
        "budget": _jsonable(r["budget"]),
        "git_commit": r["git_commit"],
        "run_name": r["run_name"],
    }
    if reason:
        rec["reason"] = reason
    return rec


def _last_steps(ds: Dataset) -> dict[str, int]:
    m = ds.metrics[ds.metrics["metric"] == "eval/success_rate"]
    return {k: int(v) for k, v in m.groupby("run_id")["step"].max().items()}


def cell_record(cell: Cell, last: dict[str, int]) -> dict[str, Any]:
    return {
        "label": cell.label,
        "config": {k: _jsonable(v) for k, v in cell.config.items()},
        "variant": cell.variant,
        "seeds": cell.seeds,
        "runs": [_run_record(r, last) for _, r in cell.runs.iterrows()],
        "excluded": [_run_record(r, last, r["reason"]) for _, r in cell.excluded.iterrows()],
        "missing_seeds": cell.missing_seeds,
    }


def record(artifact: str, ds: Dataset, cells: Sequence[Cell], **extra: Any) -> dict[str, Any]:
    """The provenance of one artifact drawn from ``cells`` of ``ds``."""
    runs = pd.concat([c.runs for c in cells], ignore_index=True) if cells else ds.runs.iloc[:0]
    excluded = pd.concat([c.excluded for c in cells], ignore_index=True) if cells else ds.runs.iloc[:0]
    last = _last_steps(ds)
    return {
        "artifact": artifact,
        "source": ds.source,
        "made_with": f"analysis {analysis_commit()}",
        "made_at": pd.Timestamp.now(tz="UTC").isoformat(timespec="seconds"),
        "experiments": sorted({c.config["experiment"] for c in cells}),
        "budget": sorted({int(b) for b in runs["budget"].dropna()}),
        "runs": len(runs),
        "statuses": dict(Counter(runs["status"])),
        "git_commits": dict(Counter(runs["git_commit"])),
        "machines": machines(ds, runs["run_id"]),
        "excluded": [_run_record(r, last, r["reason"]) for _, r in excluded.iterrows()],
        "cells": [cell_record(c, last) for c in cells],
        "statistics": STATISTICS,
        **extra,
    }


def machines(ds: Dataset, run_ids: Iterable[str]) -> dict[str, int]:
    """How many of ``run_ids`` trained on each machine: the one a run started on (the
    ``host.machine`` tag training sets) and those it was resumed on (``host.resumed_on``),
    a run counted once per machine; runs from before the tag: "not recorded"."""
    tags = ds.tags[ds.tags["key"].isin([MACHINE_TAG, RESUMED_ON_TAG])]
    of: dict[str, set[str]] = {}
    for rid, key, value in zip(tags["run_id"], tags["key"], tags["value"], strict=True):
        found = machines_in(value) if key == RESUMED_ON_TAG else [value]
        of.setdefault(rid, set()).update(found)
    return dict(Counter(m for rid in run_ids for m in sorted(of.get(rid, {"not recorded"}))))


def caption(rec: dict[str, Any]) -> str:
    """A short text of ``rec`` for a figure footer or a table caption."""
    src = rec["source"].get("export") or rec["source"].get("tracking_uri", "?")
    statuses = ", ".join(f"{n} {s.lower()}" for s, n in sorted(rec["statuses"].items()))
    seeds = sorted({tuple(c["seeds"]) for c in rec["cells"] if c["seeds"]})
    seed_text = "; ".join(", ".join(map(str, s)) for s in seeds) if len(seeds) <= 3 else "various"
    seed_text = seed_text or "none"
    commits = ", ".join(
        f"{c[:7] if c != MISSING else '?'} ({n})"
        for c, n in sorted(rec["git_commits"].items(), key=lambda x: -x[1])
    )
    budget = ", ".join(f"{float(b):.1e}".replace("e+0", "e") for b in rec["budget"]) or "?"
    parts = [
        f"experiment {', '.join(rec['experiments']) or '?'}",
        f"{rec['runs']} runs ({statuses or 'none'}) in {len(rec['cells'])} cells, seeds {seed_text}",
        f"budget {budget} env steps",
        f"code {commits or '?'}",
        f"95% percentile bootstrap of the mean over seeds ({stats.N_RESAMPLES:,} resamples, "
        f"seed {stats.SEED})",
    ]
    counts = rec.get("machines", {})
    known = [m for m in counts if m != "not recorded"]
    if len(known) > 1 or (known and "not recorded" in counts):
        unknown = f", {counts['not recorded']} runs unrecorded" if "not recorded" in counts else ""
        parts.append(f"trained on {len(known)} machine{'s' * (len(known) > 1)}{unknown} (provenance.json)")
    if rec["excluded"]:
        parts.append(f"{len(rec['excluded'])} runs not averaged (provenance.json)")
    parts.append(f"{src}, {rec['made_at'][:10]}, {rec['made_with']}")
    return " · ".join(parts)


def write(out: Path, recs: Sequence[dict[str, Any]]) -> Path:
    """Merge ``recs`` into ``out/provenance.json`` (keyed by artifact; others kept)."""
    path = out / "provenance.json"
    data = json.loads(path.read_text()) if path.is_file() else {}
    for r in recs:
        data[r["artifact"]] = r
    path.write_text(json.dumps(data, indent=1, default=_jsonable) + "\n")
    return path
