"""Planning a set of jobs, once: each job is validated, its earlier runs looked up and its
checkpoint found (:func:`prepare`); the jobs that need not train are settled, and the others
are formed into populations (:func:`plan`). ``train_population`` and the population launcher
both train what this plans; a launcher that ships a planned member to another process sends it
without its checkpoint's state (:func:`without_checkpoint`) and rereads it there
(:func:`reload_checkpoint`)."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from lwh.checkpoint import CHECKPOINT_NAME, CheckpointError, find_checkpoint
from lwh.config import ConfigError, ConfigSchema, flatten, validate
from lwh.identity import check_resumable, run_key
from lwh.train.grouping import align_pbt, form_groups, member_key
from lwh.train.jobs import Job, Member, Outcome
from lwh.train.member_checkpoint import MemberCheckpoint, read_member_checkpoint, run_checkpoint
from lwh.train.reuse import decide

log = logging.getLogger(__name__)


def prepare(job: Job, launch_dir: Path) -> Member:
    """Validate a job, decide what to do with its earlier runs (a sweep's job) and find its
    checkpoint. A member with ``skipped`` set need not train.

    Raises:
        ConfigError: the job cannot run (a bad setting, an unreadable or incompatible
            checkpoint, a run that already finished); nothing was written.
    """
    cfg = job.cfg
    s = validate(cfg)
    run_dir = Path(job.run_dir or Path.cwd())
    flat = flatten(cfg)
    key = run_key(flat)
    name = f"{s.algo_name}-{s.prior}-s{s.seed}" + (f"-t{s.sweep_trial}" if s.sweep_study else "")
    ckpt: MemberCheckpoint | None = None
    resuming = False  # a sweep's job resuming its interrupted run
    if job.reuse and s.sweep_reuse and s.tracking_backend == "mlflow" and s.resume_from is None:
        earlier = decide(s, key, launch_dir)
        if earlier.action == "skip":
            log.info("%s: %s (%s), skipped", name, earlier.why, earlier.run_dir)
            member = Member(job, s, flat, earlier.run_dir or run_dir, None, name=name, key=key)
            member.skipped, member.result = earlier.why, earlier.result
            member.status = {"finished before": "FINISHED", "pruned before": "KILLED"}.get(
                earlier.why, "RUNNING"
            )
            return member
        if earlier.action == "resume":
            assert earlier.run_dir is not None
            log.info("%s: resuming the interrupted run in %s", name, earlier.run_dir)
            run_dir = earlier.run_dir
            resuming = True
    if s.resume_from is not None:
        try:
            ckpt_path = find_checkpoint(s.resume_from)
        except FileNotFoundError as err:
            raise ConfigError(f"train.resume_from: {err}") from None
        run_dir = ckpt_path.parent.parent  # keep writing into the original run's directory
    else:
        # A re-queued job restarts in place.
        ckpt_path = run_checkpoint(run_dir) or run_dir / "checkpoints" / CHECKPOINT_NAME
    if ckpt_path.is_file():
        try:
            ckpt, ckpt_path = read_member_checkpoint(ckpt_path)
        except CheckpointError as err:
            raise ConfigError(str(err)) from None
        check_resumable(ckpt.config, flat, sweep=resuming)
    if ckpt is not None and ckpt.finished and not resuming:
        # (A sweep resuming a run that was killed after its final checkpoint but before its
        # MLflow run was closed repeats the final evaluation and closes it.)
        done = ckpt.global_steps
        if done >= s.total_steps:
            raise ConfigError(
                f"the run in {run_dir} already finished at {done} steps; "
                "raise train.total_steps to continue it"
            )
    return Member(
        job,
        s,
        flat,
        run_dir,
        ckpt,
        name=name,
        key=key,
        ckpt_path=ckpt_path if ckpt is not None else None,
    )


@dataclass
class Plan:
    """Jobs planned: ``settled`` are those that need not (or cannot) train, by job index;
    ``populations`` the others, as lists of job indices that train together (in job order),
    with their prepared ``members``."""

    settled: dict[int, Outcome] = field(default_factory=dict)
    populations: list[list[int]] = field(default_factory=list)
    members: dict[int, Member] = field(default_factory=dict)

    def groups(self) -> list[list[Member]]:
        """The populations' members."""
        return [[self.members[i] for i in group] for group in self.populations]


def plan(
    jobs: list[Job], launch_dir: Path, max_members: int | None = None, prepare_stores: bool = False
) -> Plan:
    """Prepare every job once and form populations: the runs that differ only in
    ``seed``, ``sigma_h`` and ``beta`` (:data:`lwh.train.grouping.MEMBER_KEYS`) and resume at the
    same step, at most ``max_members`` each (None: no limit); a run whose algorithm does not
    share trains alone. ``prepare_stores``: create the MLflow store and experiment of each run
    that trains now, once, before the processes that train them open it (a launcher's).

    Raises:
        ValueError: ``max_members`` below 1.
    """
    if max_members is not None and max_members < 1:
        raise ValueError(f"hydra.launcher.max_members={max_members} must be >= 1")
    out = Plan()
    keys: list[Hashable | None] = [None] * len(jobs)
    for i, job in enumerate(jobs):
        try:
            member = prepare(job, launch_dir)
        except Exception as err:  # a bad config, an unreadable checkpoint: this job alone fails
            if not isinstance(err, ConfigError):
                log.exception("job %d could not start", i)
            out.settled[i] = Outcome("FAILED", job.run_dir, error=err)
            continue
        if member.skipped:
            out.settled[i] = member.outcome()
            continue
        out.members[i] = member
    if prepare_stores:
        from lwh.tracking.store import prepare_stores as prepare_all

        mlflow_runs = [m.s for m in out.members.values() if m.s.tracking_backend == "mlflow"]
        prepare_all(((s.tracking_uri, s.experiment) for s in mlflow_runs), launch_dir)
    align_pbt(out.members)
    for i, member in out.members.items():
        keys[i] = member_key(member, i)
    groups = form_groups(keys, max_members or max(len(jobs), 1))
    out.populations = [g for g in groups if keys[g[0]] is not None]
    return out


def is_training_config(cfg: Any) -> bool:
    """Whether a composed config is an lwh run's (conf/config.yaml's schema), one that
    :func:`plan` can plan; a launcher runs other tasks' jobs without planning them."""
    return OmegaConf.is_config(cfg) and OmegaConf.get_type(cfg) is ConfigSchema


def without_checkpoint(member: Member) -> Member:
    """A planned member to ship to another process: the same without its checkpoint's state
    (a replay buffer can be gigabytes), which :func:`reload_checkpoint` reads back there."""
    return dataclasses.replace(member, ckpt=None)


def reload_checkpoint(member: Member, resume_point: tuple) -> None:
    """Read a shipped member's checkpoint back (:func:`without_checkpoint`); a member planned
    without one is left as it is.

    Raises:
        ConfigError: the checkpoint cannot be read now, or it no longer resumes where the
            population was planned to (``resume_point``: another process trained the run
            meanwhile).
    """
    if member.ckpt is not None or member.ckpt_path is None:
        return
    try:
        member.ckpt, _ = read_member_checkpoint(member.ckpt_path)
    except CheckpointError as err:
        raise ConfigError(str(err)) from None
    if member.resume_point != resume_point:
        found = member.resume_point[0] if member.resume_point else 0
        planned = resume_point[0] if resume_point else 0
        raise ConfigError(
            f"the checkpoint {member.ckpt_path} moved on since the sweep was planned (step {planned} -> "
            f"{found}): another process trained the run meanwhile; launch the sweep again"
        )
