"""One group of a multirun run in this process: every job through Hydra's own ``run_job`` with
the real task function, so job callbacks, ``hydra.job.env_set``, ``.hydra/`` files and each
job's JobReturn are Hydra's.

A population (:class:`Group` with members) runs through ``lwh.train.train_gated``: each job's
``run_job`` in a thread of its own; run.py's task calls ``lwh.train.train``, which waits in the
gate until every job of the group came in; the population then trains on this process's main
thread, and each job's ``train`` returns its own member's result. A job that is not an lwh
training job (another task) runs as it is, on the main thread.
"""

import contextlib
import functools
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import configure_log, run_job, setup_globals
from hydra.types import HydraContext, TaskFunction

from lwh.tracking.runlog import OwnLines, about

from .jobenv import cap_thread_env, thread_report
from .launcher_log import attach_launcher_log, detach_launcher_log
from .sweep_jobs import DIR_KEY, SUBDIR_KEY, JobResult, SweepJob, picklable, result_of

log = logging.getLogger(__name__)


@dataclass
class Group:
    """What one process runs: the task and Hydra's context, and the group's jobs; ``members``
    are their planned ``lwh.train.Member``s (None: the one job is not an lwh training job),
    which resume together at ``resume_point``."""

    task_function: TaskFunction
    hydra_context: HydraContext
    jobs: list[SweepJob]
    members: list[Any] | None = None
    resume_point: tuple = ()
    #: Hydra's singletons (config store, plugins) for a process that did not compose the sweep.
    singletons: dict[str, Any] | None = None
    #: Plan the members again before they train (a requeued submitit job: the runs trained
    #: since the launcher planned them, and now resume from their checkpoints).
    replan: bool = False

    def shipped(self) -> "Group":
        """The group to send to another process: the members without their checkpoints'
        state (reread there), Hydra's singletons with it."""
        from lwh.train.plan import without_checkpoint

        members = None if self.members is None else [without_checkpoint(m) for m in self.members]
        return Group(
            self.task_function,
            self.hydra_context,
            self.jobs,
            members,
            self.resume_point,
            Singleton.get_state(),
            self.replan,
        )


def run_group(group: Group, launch_dir: str, in_worker: bool) -> list[JobResult]:
    """Run the group's jobs here (see the module's docstring); each job's result, in order.
    A population's log lines go to every job's log file and end with this process's thread
    pools (:func:`~.jobenv.thread_report`).

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM (a population's runs end KILLED).
    """
    if in_worker:
        cap_thread_env()  # before numpy and torch load (spawn; a fork server's are loaded)
    if group.singletons is not None:
        Singleton.set_state(group.singletons)
        setup_globals()
    if group.members is None:
        (job,) = group.jobs
        ret = run_job(group.task_function, job.config, DIR_KEY, SUBDIR_KEY, group.hydra_context)
        return [_sent(result_of(ret, None, None), in_worker)]
    from lwh.train import Gated, train_gated

    # One log set-up for the group (population_logging): run_job's would send the
    # population's lines to the last job's file only.
    calls = [
        functools.partial(
            run_job, group.task_function, job.config, DIR_KEY, SUBDIR_KEY, group.hydra_context, False
        )
        for job in group.jobs
    ]
    gated: dict[int, Gated] = {}
    with population_logging(group.jobs, Path(launch_dir)) as own_lines:
        for batch in _planned(group, Path(launch_dir)):  # one population (or its settled jobs) each
            for k, planned in batch:
                if own_lines and isinstance(getattr(planned, "run_dir", None), Path):
                    own_lines[k].add(planned.run_dir)  # a run it resumes elsewhere
            gated.update({k: Gated(group.jobs[k].output_dir, planned, calls[k]) for k, planned in batch})
            train_gated([gated[k] for k, _ in batch], Path(launch_dir))
        log.info("%s", thread_report(), extra=about(*(job.output_dir for job in group.jobs)))
    return [_sent(result_of(g.returned, g.answer, g.raised), in_worker) for _, g in sorted(gated.items())]


def _planned(group: Group, launch_dir: Path) -> list[list[tuple[int, Any]]]:
    """The group's jobs (by position) with what each is to do (a member, or the outcome of a
    job that fails or need not train), one population a batch: the launcher's plan, the
    members' checkpoints read back; or, planned again (``replan``), as many populations as
    the runs' checkpoints now make."""
    from lwh.train import ConfigError, Outcome, plan
    from lwh.train.plan import reload_checkpoint

    assert group.members is not None
    if group.replan:
        again = plan([m.job for m in group.members], launch_dir)
        batches = [[(k, again.members[k]) for k in population] for population in again.populations]
        return [sorted(again.settled.items()), *batches]
    batch: list[tuple[int, Any]] = []
    for k, (job, member) in enumerate(zip(group.jobs, group.members, strict=True)):
        try:
            reload_checkpoint(member, group.resume_point)
            batch.append((k, member))
        except ConfigError as err:  # its job fails alone, through its task
            batch.append((k, Outcome("FAILED", job.output_dir, error=err)))
    return [batch]


def run_settled(
    job: SweepJob, outcome: Any, task_function: TaskFunction, hydra_context: HydraContext, launch_dir: str
) -> JobResult:
    """A job the plan settled (finished before, training elsewhere, a bad config), through
    ``run_job`` here: its ``train`` is answered with ``outcome`` at once."""
    from lwh.train import Gated, train_gated

    call = functools.partial(run_job, task_function, job.config, DIR_KEY, SUBDIR_KEY, hydra_context)
    gated = Gated(job.output_dir, outcome, call)
    train_gated([gated], Path(launch_dir))
    return result_of(gated.returned, gated.answer, gated.raised)


def _sent(result: JobResult, in_worker: bool) -> JobResult:
    return picklable(result) if in_worker else result


@contextlib.contextmanager
def population_logging(jobs: list[SweepJob], launch_dir: Path) -> Iterator[list[OwnLines]]:
    """The group's log lines: the first job's ``hydra.job_logging`` set up as ``run_job``
    would, each file it opens in that job's output directory also opened at the same place
    in each other job's (``<output_dir>/<job name>.log``), and every line in the sweep's
    launcher log (``multirun.log``).

    A population of one writes all its lines to its job's files. In a larger one each job's
    files take only the lines about its run (``lwh.tracking.runlog.about``); the population's shared
    lines are in the launcher log. Yields each job's filter (empty for a population of one),
    to which the caller adds the directory of a run the job resumes elsewhere."""
    first = jobs[0]
    for job in jobs:
        job.output_dir.mkdir(parents=True, exist_ok=True)
    hydra_config = HydraConfig.instance()
    before = hydra_config.cfg
    try:
        hydra_config.set_config(first.config)
        configure_log(first.config.hydra.job_logging, first.config.hydra.verbose)
    finally:
        hydra_config.cfg = before
    root = logging.getLogger()
    added: list[logging.Handler] = []
    own = [OwnLines([job.output_dir]) for job in jobs] if len(jobs) > 1 else []
    for handler in list(root.handlers):
        if not isinstance(handler, logging.FileHandler):
            continue
        where = Path(os.path.abspath(handler.baseFilename))
        if not where.is_relative_to(first.output_dir):
            continue
        if own:
            handler.addFilter(own[0])
        for k, job in enumerate(jobs[1:], 1):
            path = job.output_dir / where.relative_to(first.output_dir)
            path.parent.mkdir(parents=True, exist_ok=True)
            copy = logging.FileHandler(path, mode=handler.mode, encoding=handler.encoding)
            copy.setFormatter(handler.formatter)
            copy.setLevel(handler.level)
            copy.addFilter(own[k])
            root.addHandler(copy)
            added.append(copy)
    launcher_log = attach_launcher_log(launch_dir / str(first.config.hydra.sweep.dir))
    try:
        yield own
    finally:
        detach_launcher_log(launcher_log)
        for handler in added:
            root.removeHandler(handler)
            handler.close()
