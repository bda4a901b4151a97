"""What a sweep's job does with the earlier runs of its key (docs/sweeps.md): train it anew,
skip it (finished before, or trained elsewhere now) or resume its interrupted run."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from lwh.checkpoint import CheckpointError
from lwh.config import Settings
from lwh.identity import is_alive
from lwh.tracking.previous import PreviousRun
from lwh.tracking.runlog import about
from lwh.tracking.tags import PROCESS_DIED
from lwh.tracking.uri import resolve_tracking_uri
from lwh.train.jobs import Member
from lwh.train.member_checkpoint import read_member_checkpoint, run_checkpoint

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Earlier:
    """The decision: ``train``, ``skip`` (``why``: "finished before", with its ``result``,
    "pruned before" or "running elsewhere") or ``resume`` (in ``run_dir``)."""

    action: str
    run_dir: Path | None = None
    why: str = ""
    result: dict[str, float] | None = None


def earlier_result_in(run_dir: Path) -> dict[str, float] | None:
    """A skipped run's final evaluation, from its result.json (None if it has none here)."""
    try:
        result = json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError):
        return None
    return {k: float(v) for k, v in result.items() if k.startswith("eval/")}


def decide(s: Settings, key: str, launch_dir: Path, retire: bool = True) -> Earlier:
    """Look up the earlier runs of ``key`` (newest first) and decide. ``retire``: soft-delete
    an interrupted run that left no checkpoint (it is trained anew)."""
    from lwh.tracking.previous import previous_runs, retire_run, run_that_counts

    uri = resolve_tracking_uri(s.tracking_uri, launch_dir)
    earlier = previous_runs(uri, s.experiment, key)
    prev = run_that_counts(earlier)
    if prev is None:
        return Earlier("train")
    if prev.status == "FINISHED":
        result = earlier_result_in(prev.run_dir) if prev.run_dir is not None else None
        if result is None and prev.success_rate is not None:  # its directory is elsewhere
            result = {"eval/success_rate": prev.success_rate}
        return Earlier("skip", prev.run_dir, "finished before", result)
    if prev.pruned:  # its study's pruner stopped it: the study has its outcome
        return Earlier("skip", prev.run_dir, "pruned before")
    if prev.status == "FAILED":
        if (prev.failure or "").startswith(PROCESS_DIED) and _resumable(prev, key):
            # Killed from outside, not by its own error: it goes on from its checkpoint.
            log.info("run %s (key %s): its process died; resuming it", prev.run_id, key)
            return Earlier("resume", prev.run_dir)
        log.info("run %s (key %s) failed before: training it anew", prev.run_id, key)
        return Earlier("train")  # the failed run stays, for its record
    # RUNNING or KILLED: alive elsewhere, or interrupted (kill -9 leaves RUNNING).
    if is_alive(prev.run_dir, prev.status, prev.last_seen_s, time.time()):
        return Earlier("skip", prev.run_dir, "running elsewhere")
    if prev.run_dir is None or not prev.run_dir.is_dir():
        # Its directory (and any checkpoint) is not on this machine: train anew, and leave
        # the earlier run alone (it may live on elsewhere).
        log.info(
            "run %s (key %s): its directory %s is not here; training it anew", prev.run_id, key, prev.run_dir
        )
        return Earlier("train")
    if _resumable(prev, key):
        return Earlier("resume", prev.run_dir)
    if retire:
        log.info("run %s (key %s) stopped before a checkpoint: training it anew", prev.run_id, key)
        retire_run(uri, prev.run_id, "interrupted before its first checkpoint; trained anew")
    return Earlier("train")


def _resumable(prev: PreviousRun, key: str) -> bool:
    """Whether the earlier run's directory is here with a checkpoint of that run."""
    if prev.run_dir is None or not prev.run_dir.is_dir():
        return False
    path = run_checkpoint(prev.run_dir)
    if path is None:
        log.info("run %s (key %s) has no checkpoint in %s", prev.run_id, key, prev.run_dir)
        return False
    try:
        ckpt, _ = read_member_checkpoint(path)
    except CheckpointError as err:
        log.info("run %s (key %s) has no usable checkpoint (%s)", prev.run_id, key, err)
        return False
    return ckpt.run_id == prev.run_id


def fail_abandoned_members(members: list[Member], launch_dir: Path, reason: str) -> int:
    """End FAILED (``reason`` as the failure tag) the tracked runs of ``members`` that a
    process which died left RUNNING; how many it ended. Called by a launcher that saw the
    process (a worker, a cluster job) end without its results."""
    from lwh.tracking.previous import fail_abandoned

    ended = 0
    for m in members:
        if m.s.tracking_backend != "mlflow" or not m.key:
            continue
        try:
            uri = resolve_tracking_uri(m.s.tracking_uri, launch_dir)
            ended += len(fail_abandoned(uri, m.s.experiment, m.key, m.run_dir, reason))
        except Exception:  # the store is what failed: the others are still looked at
            log.exception("%s: could not end its abandoned run", m.name, extra=about(m.run_dir))
    return ended
