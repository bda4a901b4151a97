"""Finished runs brought back from analysis exports into an MLflow store.

An export (``python -m analysis export``, :mod:`analysis.export`) is what outlives a
machine: the MLflow store does not. ``python -m experiments adopt <preset> --from-export
FILE`` gives each cell of the preset that has no run yet the newest FINISHED run of the
exports with the cell's run key, written into the preset's experiment as a new run, so that
the sweep skips the cell and ``status``, ``analysis`` and a later ``export`` see the grid
whole. Runs that had not finished when the file was exported are never restored: their
checkpoints stayed on the machine that is gone, and the sweep trains them anew.

What a restored run holds is what the export holds: every param and tag (system ``mlflow.*``
tags aside), the exported metric histories (each point timestamped with the run's end
time: exports keep no timestamps), its status and times, and, when the export has them, the
first episodes of its final evaluation as ``evaluation/final_trajectories.npz`` (x, y and
speed rounded as exported; ``success`` for those episodes only). It is tagged
:data:`~lwh.tracking.tags.COPIED_FROM_TAG` = ``export:<file>#<run id>``. Checkpoints and the
other artifacts are not in an export and are not restored.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lwh.tracking.copy import write_run
from lwh.tracking.tags import COPIED_FROM_TAG, RUN_KEY_TAG
from lwh.tracking.tags import EARLIER_COPY_TAG as EARLIER_COPY_TAG  # on a restored copy: its original's


class ExportRuns:
    """The FINISHED runs of one or more exports, found by run key.

    Args:
        paths: export files (``analysis.export`` zips); a run in several is taken from the
            file exported last, as :func:`analysis.export.read_exports` reads them.
    """

    def __init__(self, paths: Sequence[Path]):
        from analysis.export import read_export, read_exports

        self.paths = [Path(p) for p in paths]
        parts = []
        for path in self.paths:
            try:
                parts.append((read_export(path), path))
            except Exception as err:  # not a zip, not an export, a damaged table
                raise SystemExit(f"error: --from-export: {path}: {err}") from None
        # One file: the table just read; several: read as one (read_exports' dedupe rules).
        self.ds = parts[0][0] if len(parts) == 1 else read_exports(self.paths)
        # Which file each run is taken from: the one exported last (read_exports' rule).
        parts.sort(key=lambda part: str(part[0].source.get("exported_at", "")))
        self.origin = {rid: str(path) for part, path in parts for rid in part.runs["run_id"]}
        keys = self.ds.tags[self.ds.tags["key"] == RUN_KEY_TAG]
        key_of = dict(zip(keys["run_id"], keys["value"], strict=True))
        # Newest first (by start time, as a sweep orders a key's runs).
        runs = self.ds.runs.sort_values(["start_time", "run_id"], ascending=[False, True], na_position="last")
        self.by_key: dict[str, list[str]] = {}
        self.unfinished: dict[str, list[str]] = {}
        for rid, status in zip(runs["run_id"], runs["status"], strict=True):
            if rid not in key_of:
                continue
            if status == "FINISHED":
                self.by_key.setdefault(key_of[rid], []).append(rid)
            else:
                self.unfinished.setdefault(key_of[rid], []).append(status)

    def has(self, key: str, taken: set[str]) -> bool:
        """Whether a finished run with run key ``key`` not in ``taken`` is in the exports."""
        return any(rid not in taken for rid in self.by_key.get(key, []))

    def take(self, key: str, taken: set[str]) -> str | None:
        """The newest finished run with run key ``key`` not in ``taken`` (then added to it)."""
        for rid in self.by_key.get(key, []):
            if rid not in taken:
                taken.add(rid)
                return rid
        return None

    def why_not(self, key: str) -> str:
        """Why the exports give the key no run: "" if they have none of it, else the states
        they have it in (a run exported while it trained is not restored)."""
        states = self.unfinished.get(key, [])
        if not states:
            return ""
        return f"; the export has it {'/'.join(sorted(set(states)))} only (not restored: the sweep trains it)"

    def describe(self, run_id: str) -> str:
        """``<file>#<run id>``: where a restored run came from."""
        return f"{self.origin[run_id]}#{run_id}"

    def restore(self, client: Any, run_id: str, experiment_id: str, tags: dict[str, str]) -> str:
        """Write exported run ``run_id`` into ``experiment_id`` as a new run; its id.

        ``tags`` are set over the exported ones; the run key tag is written last, once the
        run is complete and terminated, so that a restore cut short is never taken for the
        cell's run (:func:`lwh.tracking.copy.write_run`: the partial run is deleted, soft,
        and the error raised)."""
        from mlflow.entities import Metric

        ds = self.ds
        row = ds.runs[ds.runs["run_id"] == run_id].iloc[0]
        now = int(time.time() * 1000)
        start = int(row["start_time"]) if not pd.isna(row["start_time"]) else now
        end = int(row["end_time"]) if not pd.isna(row["end_time"]) else now
        old_tags = ds.tags[ds.tags["run_id"] == run_id]
        exported = dict(zip(old_tags["key"], old_tags["value"], strict=True))
        new_tags = {k: v for k, v in exported.items() if not k.startswith("mlflow.")}
        if COPIED_FROM_TAG in new_tags:  # it was a copy already (Table I's run in Fig. 6)
            new_tags[EARLIER_COPY_TAG] = new_tags[COPIED_FROM_TAG]
        new_tags.update(tags)
        new_tags[COPIED_FROM_TAG] = f"export:{self.describe(run_id)}"
        m = ds.metrics[ds.metrics["run_id"] == run_id]
        metrics = [
            Metric(k, float(v), end, int(s))
            for k, s, v in zip(m["metric"], m["step"], m["value"], strict=True)
        ]
        arrays = _trajectory_arrays(ds.trajectories_of([run_id]))

        def artifacts(new_id: str) -> None:
            if not arrays:
                return
            from analysis.load import TRAJECTORY_ARTIFACT

            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / Path(TRAJECTORY_ARTIFACT).name
                np.savez_compressed(path, **arrays)
                client.log_artifact(new_id, str(path), str(Path(TRAJECTORY_ARTIFACT).parent))

        return write_run(
            client,
            experiment_id,
            run_name=row["run_name"] if row["run_name"] != "-" else exported.get("mlflow.runName") or None,
            start_time=start,
            end_time=end,
            status="FINISHED",
            params=ds.params_of(run_id),
            tags=new_tags,
            metrics=metrics,
            artifacts=artifacts,
        )


def _trajectory_arrays(traj: pd.DataFrame) -> dict[str, np.ndarray]:
    """The ``final_trajectories.npz`` arrays (``episode_<k>`` of shape (T + 1, 3) and
    ``success`` of shape (K,)) of one run's exported episodes; {} if it has none."""
    if traj.empty:
        return {}
    out: dict[str, np.ndarray] = {}
    episodes = sorted(int(k) for k in traj["episode"].unique())
    success = np.zeros(max(episodes) + 1, dtype=bool)
    for k in episodes:
        ep = traj[traj["episode"] == k].sort_values("t")
        out[f"episode_{k}"] = ep[["x", "y", "speed_mps"]].to_numpy(dtype=np.float64)
        success[k] = bool(ep["success"].iloc[0])
    out["success"] = success
    return out
