"""``python -m experiments status <tuning preset>``: where a preset's Optuna studies stand,
from MLflow only (each study's parent run and its trials' runs): per study, the trials done
of those asked for, the best value and its params, and a row per trial (its state, value,
steps and searched settings)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from lwh.identity import is_alive
from lwh.tracking.runs import UnknownExperimentError, iter_runs
from lwh.tracking.tags import (
    BEST_PARAMS_TAG,
    BEST_TRIAL_TAG,
    N_TRIALS_TAG,
    PROGRESS_TAG,
    PRUNED_TAG,
    RUN_DIR_TAG,
    STUDY_ROLE_TAG,
    STUDY_TAG,
    SWEEP_TAG,
    TRIAL_STATE_TAG,
    TRIAL_TAG,
    TRIAL_VALUE_TAG,
    Progress,
)


def _state(run: Any, now: float) -> str:
    """done, pruned, failed (as told to the study), else as ``experiments status`` says of a
    run: done, failed, killed, running or stalled."""
    told = run.tags.get(TRIAL_STATE_TAG)
    if told:
        return {"COMPLETE": "done", "PRUNED": "pruned", "FAIL": "failed"}.get(told, told.lower())
    if run.tags.get(PRUNED_TAG):
        return "pruned"
    if run.status == "FINISHED":
        return "done"
    if run.status in ("FAILED", "KILLED"):
        return run.status.lower()
    beat = Progress.parse(run.tags.get(PROGRESS_TAG))
    last = float(beat.time) if beat and beat.time is not None else (run.start_time or 0) / 1000
    run_dir = run.tags.get(RUN_DIR_TAG)
    return "running" if is_alive(Path(run_dir) if run_dir else None, run.status, last, now) else "stalled"


def render_studies(uri: str, experiment: str, preset: str, now: float | None = None) -> str:
    """The report (see the module's docstring)."""
    now = time.time() if now is None else now
    try:
        runs = list(iter_runs(uri, [experiment], tags={SWEEP_TAG: preset}))
    except (UnknownExperimentError, FileNotFoundError):
        return f"{preset}: no runs yet in {uri} (experiment {experiment})"
    parents = [r for r in runs if r.tags.get(STUDY_ROLE_TAG) == "parent"]
    if not parents:
        return f"{preset}: no study yet in {uri} (experiment {experiment})"
    lines = []
    for parent in parents:
        name = parent.tags[STUDY_TAG]
        trials = sorted(
            (r for r in runs if r.tags.get(STUDY_TAG) == name and r is not parent and TRIAL_TAG in r.tags),
            key=lambda r: int(r.tags[TRIAL_TAG]),
        )
        space = sorted(k.removeprefix("space.") for k in parent.params if k.startswith("space."))
        states = [_state(r, now) for r in trials]
        asked = parent.tags.get(N_TRIALS_TAG, "?")
        ended = sum(s in ("done", "pruned", "failed") for s in states)
        counts = ", ".join(
            f"{states.count(s)} {s}"
            for s in ("done", "pruned", "failed", "running", "stalled")
            if s in states
        )
        lines.append(
            f"study {name} ({parent.status.lower()}): {ended} of {asked} trials ended "
            f"({counts or 'none yet'})"
        )
        lines.append(
            f"  objective: {parent.params.get('objective', '?')}, {parent.params.get('direction', '?')}"
        )
        best = parent.tags.get(BEST_TRIAL_TAG)
        if best is not None:
            value = parent.metrics.get("study/best_value")
            shown = f"{value:.4g}" if value is not None else "?"
            lines.append(f"  best: trial {best}, value {shown}, {parent.tags.get(BEST_PARAMS_TAG, '')}")
        header = ["trial", "state", "value", "steps", *space]
        rows = [header]
        for run, state in zip(trials, states, strict=True):
            beat = Progress.parse(run.tags.get(PROGRESS_TAG))
            steps = f"{beat.steps:,}" if beat and beat.steps is not None else "-"
            value = run.tags.get(TRIAL_VALUE_TAG)
            rows.append(
                [run.tags[TRIAL_TAG], state, f"{float(value):.4g}" if value else "-", steps]
                + [_short(run.params.get(k, "-")) for k in space]
            )
        widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
        lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        lines.append("")
    return "\n".join(lines).rstrip()


def _short(value: str) -> str:
    try:
        return f"{float(value):.4g}"
    except ValueError:
        return value


def is_study_preset(sweeper: dict[str, Any]) -> bool:
    """Whether a preset's ``hydra.sweeper`` runs an Optuna study."""
    return "OptunaSweeper" in str(sweeper.get("_target_", "")) or bool(
        json.dumps(sweeper.get("params", {})).count('"type"')
    )
