"""A member's tracked run: its tracker (timed), its tags, and its heartbeat."""

from __future__ import annotations

import logging
import subprocess
import time
from pathlib import Path
from typing import Any

from lwh.config import Settings
from lwh.machine import RESUMED_ON_TAG, machines_in
from lwh.tracking import NullTracker, Tracker
from lwh.tracking.runlog import about
from lwh.tracking.tags import (
    CELL_TAG,
    GIT_COMMIT_TAG,
    GIT_DIRTY_TAG,
    PARENT_RUN_TAG,
    PROGRESS_TAG,
    RUN_KEY_TAG,
    STUDY_TAG,
    SWEEP_ARGS_TAG,
    SWEEP_TAG,
    TRIAL_TAG,
    VARIANT_TAG,
    Progress,
)
from lwh.tracking.uri import resolve_tracking_uri
from lwh.train.jobs import Member

log = logging.getLogger(__name__)

#: Seconds between a run's ``lwh.progress`` tags (its heartbeat for ``experiments status``).
HEARTBEAT_S = 60.0


def git_tags(directory: Path) -> dict[str, str]:
    """``git.commit`` and ``git.dirty`` of the repository at ``directory`` (if any)."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {GIT_COMMIT_TAG: "unknown", GIT_DIRTY_TAG: "unknown"}
    return {GIT_COMMIT_TAG: commit, GIT_DIRTY_TAG: str(bool(status.strip())).lower()}


def make_tracker(
    s: Settings, launch_dir: Path, run_name: str, tags: dict[str, str], resume_run_id: str | None
) -> Tracker:
    """MLflow (default) or nothing."""
    if s.tracking_backend == "none":
        return NullTracker()
    from lwh.tracking.mlflow_tracker import MlflowTracker

    uri = resolve_tracking_uri(s.tracking_uri, launch_dir)
    return MlflowTracker(
        uri, s.experiment, launch_dir / "mlruns", run_name, tags, resume_run_id, s.flush_every_s
    )


def sweep_tags(m: Member) -> dict[str, str]:
    """The run's key and its place in a sweep, as MLflow tags."""
    tags = {RUN_KEY_TAG: m.key}
    if m.s.sweep_name:
        tags[SWEEP_TAG] = m.s.sweep_name
        tags[VARIANT_TAG] = m.s.sweep_variant
        tags[CELL_TAG] = m.s.sweep_cell
        tags[SWEEP_ARGS_TAG] = m.s.sweep_args
    if m.s.sweep_study:  # a trial of an Optuna study: the child of the study's run
        tags[STUDY_TAG] = m.s.sweep_study
        tags[TRIAL_TAG] = str(m.s.sweep_trial)
        if m.s.sweep_parent_run:
            tags[PARENT_RUN_TAG] = m.s.sweep_parent_run
    return tags


def heartbeat(m: Member, steps: int, fps: float, force: bool = False) -> None:
    """``lwh.progress``: steps done, the run's rate since this process took it on (start or
    resume, evaluations included), the steps it took it on at and the time (what
    ``experiments status`` reads); at most every HEARTBEAT_S seconds."""
    now = time.time()
    if force or now - m.last_beat >= HEARTBEAT_S:
        # time: whole seconds, never later than the beat; fps is since start_steps, where this
        # process took the run on.
        progress = Progress(int(steps), m.s.total_steps, fps, int(now), m.start_steps)
        m.last_beat = now
        try:
            m.tracker.set_tags({PROGRESS_TAG: progress.to_tag()})
        except Exception as err:  # a tracking outage must not stop training
            log.warning("%s: could not write its progress tag (%s)", m.name, err, extra=about(m.run_dir))


def resumed_before(m: Member) -> list[str]:
    """The machines a resumed run was resumed on before: its checkpoint's list, else (a
    checkpoint from before the list) its ``host.resumed_on`` tag."""
    assert m.ckpt is not None
    if m.ckpt.resumed_on is not None:
        return list(m.ckpt.resumed_on)
    return machines_in(getattr(m.tracker, "previous_tags", {}).get(RESUMED_ON_TAG, ""))


class TimedTracker:
    """Wraps a tracker and adds up the time spent in it (reported in result.json)."""

    def __init__(self, inner: Tracker):
        self.inner, self.seconds = inner, 0.0
        self.run_id = inner.run_id

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.inner, name)
        if not callable(attr):
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed
