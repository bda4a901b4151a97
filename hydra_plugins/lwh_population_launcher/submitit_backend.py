"""``hydra.launcher.backend=submitit``: the population launcher's groups as submitit jobs.

Each submitit job trains ``cpus_per_task`` groups, one process each (a job of one core
trains one population in its own process). The launcher submits all jobs at once (a SLURM
job array, at most ``array_parallelism`` running), waits for them, and reads each job's
outcomes back. A job that fails, is cancelled or dies without a result fails only its own
groups' runs. On pre-emption, or at a time-out while ``max_num_timeout`` allows, submitit
requeues the job with the same groups: the signal first stops the runs as SIGTERM does (they
end KILLED), and the requeued job resumes each from the checkpoint in its run directory.
"""

import contextlib
import logging
import os
import signal
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from .group_run import run_group
from .jobenv import cap_thread_env
from .processes import run_in_processes
from .slurm_status import use_squeue_where_no_accounting
from .sweep_jobs import JobResult

log = logging.getLogger(__name__)

#: Executors of ``submitit.AutoExecutor`` this backend takes.
CLUSTERS = ("slurm", "local", "debug")


@dataclass
class SubmititConf:
    """``hydra.launcher.submitit.*``: where and how each job of populations runs."""

    #: ``slurm``; ``local``: jobs as processes on this machine (all at once, for trying a
    #: set-up out); ``debug``: in the launching process, one after another.
    cluster: str = "slurm"
    #: submitit's files: pickled jobs and results, each job's stdout and stderr.
    folder: str = "${hydra.sweep.dir}/.submitit/%j"
    #: SLURM partition (null: the cluster's default).
    partition: str | None = None
    #: A job's wall-clock limit, minutes. A population of 16 LwH runs of 1.4e7 steps takes
    #: about 2.5 h on one core of the benchmark machine (25,000 env steps/s); one that runs
    #: longer is requeued and resumes (``max_num_timeout``).
    timeout_min: int = 480
    #: Cores of a job: it trains that many populations at once, one process each.
    cpus_per_task: int = 1
    #: Memory of a job, GB. Measured peaks: a population of 16 LwH runs 0.58 GB, one run
    #: 0.48 GB; DDPGfD about 1 GB per member (its replay buffers: 3.0 GB for 3 members).
    mem_gb: float = 8
    #: Most jobs of the array running at once.
    array_parallelism: int = 256
    #: Requeues after a time-out (pre-emption always requeues); the runs resume.
    max_num_timeout: int = 3
    #: Further sbatch options, e.g. ``{account: ..., qos: ...}``.
    additional_parameters: dict[str, Any] = field(default_factory=dict)
    #: Shell lines run before the job (``module load ...``); thread caps by default.
    setup: list[str] = field(
        default_factory=lambda: ["export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1"]
    )
    #: Job name.
    name: str = "${hydra.job.name}"


class GroupsJob:
    """One submitit job: run its groups (``processes.ship``'s payloads) and return each
    group's results, in order.

    One group runs in the job's process; several run in a process each. submitit calls
    :meth:`checkpoint` on pre-emption or at a time-out: the job is resubmitted with the same
    groups, to be planned again where it runs (``requeued``): the launcher's plan is from
    before the runs trained, and each run now resumes from its checkpoint. A job that SLURM
    restarted by itself (``scontrol requeue``: ``SLURM_RESTART_COUNT`` > 0) is planned again
    likewise.
    """

    def __init__(
        self, in_worker: bool = True, start_method: str | None = None, requeued: bool = False
    ) -> None:
        self.in_worker = in_worker  # False: the debug executor runs the job in the launcher
        self.start_method = start_method  # of the job's worker processes (None: the default)
        self.requeued = requeued

    def __call__(
        self, groups: list[list[int]], payloads: list[bytes], launch_dir: str
    ) -> list[list[JobResult]]:
        import cloudpickle

        cap_thread_env()
        if getattr(self, "requeued", False) or slurm_restarted():
            payloads = [_replanned(p) for p in payloads]
        with _requeue_signal_stops_runs() if self.in_worker else contextlib.nullcontext():
            if len(payloads) == 1:
                return [run_group(cloudpickle.loads(payloads[0]), launch_dir, in_worker=self.in_worker)]
            by_group = {
                tuple(g): o
                for g, o in run_in_processes(
                    payloads, launch_dir, len(payloads), groups, getattr(self, "start_method", None)
                )
            }
            return [by_group[tuple(g)] for g in groups]

    def checkpoint(self, groups: list[list[int]], payloads: list[bytes], launch_dir: str) -> Any:
        """Resubmit the same groups, planned again there; each run resumes from its own
        checkpoint."""
        import submitit

        requeued = GroupsJob(self.in_worker, getattr(self, "start_method", None), requeued=True)
        return submitit.helpers.DelayedSubmission(requeued, groups, payloads, launch_dir)


def slurm_restarted() -> bool:
    """Whether SLURM itself restarted this job (``scontrol requeue``, a pre-emption with
    requeue, a node that failed): it then runs the job as first submitted, whose plan is
    from before its runs trained, so it must be planned again as submitit's own requeue is."""
    try:
        return int(os.environ.get("SLURM_RESTART_COUNT", "0")) > 0
    except ValueError:
        return False


def _replanned(payload: bytes) -> bytes:
    """A shipped group marked to be planned again where it runs (``Group.replan``)."""
    import cloudpickle

    group = cloudpickle.loads(payload)
    group.replan = True
    return cloudpickle.dumps(group)


class RequeueSignal(KeyboardInterrupt):
    """submitit's requeue signal, raised where the job is: the training loop ends its runs
    KILLED, as on SIGTERM (and stops a job's worker processes)."""


@contextlib.contextmanager
def _requeue_signal_stops_runs() -> Iterator[None]:
    """Route submitit's pre-emption / time-out signal through the runs first. submitit's own
    handler (checkpoint, requeue, exit) would otherwise exit in the middle of training and
    leave the runs FAILED, which a requeued job does not resume but trains anew."""
    import submitit

    signum = submitit.JobEnvironment._usr_sig()  # USR2 unless SUBMITIT_PREEMPT_SIGNAL says otherwise
    submitits = signal.getsignal(signum)
    if not callable(submitits):  # not in a submitit job
        yield
        return
    caught: list[Any] = []

    def stop_runs(sig: int, frame: Any) -> None:
        caught.append(frame)
        raise RequeueSignal(f"signal {sig}")

    signal.signal(signum, stop_runs)
    try:
        yield
    except KeyboardInterrupt:
        if not caught:
            raise
        submitits(signum, caught[0])  # checkpoint and requeue, then exit
        raise
    finally:
        signal.signal(signum, submitits)


def no_result_error(job: Any, err: BaseException) -> RuntimeError:
    """The error of a submitit job that has no result, named by the error it died of: a
    failed job's message holds its traceback between two dashed lines, whose last line is
    the exception."""
    text = str(err)
    parts = text.split("-" * 22)
    lines = [line.strip() for line in (parts[1] if len(parts) > 2 else text).splitlines() if line.strip()]
    what = lines[-1] if len(parts) > 2 and lines else lines[0] if lines else repr(err)
    why = _scheduler_reason(job)
    return RuntimeError(
        f"submitit job {job.job_id} ended without a result: {what}{f' ({why})' if why else ''}"
    )


def _scheduler_reason(job: Any) -> str:
    """What SLURM said when it ended a job (``slurmstepd: error: ...`` in its stderr: a memory
    limit, a cancellation, a time limit), the last such line; empty if it said nothing."""
    try:
        text = job.paths.stderr.read_text(errors="replace")
    except (OSError, AttributeError):
        return ""
    said = [
        ln.split("error:", 1)[1].strip() for ln in text.splitlines() if "slurmstepd" in ln and "error:" in ln
    ]
    memory = [x for x in said if "memory limit" in x]
    return f"slurm: {(memory or said)[-1]}" if said else ""


def make_executor(conf: SubmititConf) -> Any:
    """A ``submitit.AutoExecutor`` for ``hydra.launcher.submitit`` (resolved)."""
    import submitit

    if conf.cluster not in CLUSTERS:
        choices = ", ".join(CLUSTERS)
        raise ValueError(f"hydra.launcher.submitit.cluster={conf.cluster!r} must be one of {choices}")
    if conf.cpus_per_task < 1:
        raise ValueError(f"hydra.launcher.submitit.cpus_per_task={conf.cpus_per_task} must be >= 1")
    init = {f"{conf.cluster}_max_num_timeout": conf.max_num_timeout} if conf.cluster != "debug" else {}
    executor = submitit.AutoExecutor(folder=conf.folder, cluster=conf.cluster, **init)
    executor.update_parameters(
        name=conf.name,
        timeout_min=conf.timeout_min,
        cpus_per_task=conf.cpus_per_task,
        mem_gb=conf.mem_gb,
        slurm_partition=conf.partition,
        slurm_array_parallelism=conf.array_parallelism,
        slurm_additional_parameters=dict(conf.additional_parameters),
        slurm_setup=list(conf.setup),
        local_setup=list(conf.setup),
    )
    return executor


def run_on_submitit(
    conf: SubmititConf,
    jobs: list[list[list[int]]],
    payloads: list[list[bytes]],
    launch_dir: str,
    start_method: str | None = None,
) -> Iterator[tuple[list[int], list[JobResult]]]:
    """Submit one submitit job per entry of ``jobs`` (its groups, with their payloads) and
    yield (group, results) as the jobs end. A job without a result fails its groups' jobs
    (results without a JobReturn). On Ctrl-C the jobs still running are cancelled (their runs end KILLED) and
    KeyboardInterrupt is raised again."""
    import submitit

    if not jobs:  # a re-run with every job done
        return
    if conf.cluster == "slurm":
        use_squeue_where_no_accounting()  # no sacct warnings on every poll (slurm_status)
    executor = make_executor(conf)
    submitted = executor.map_array(
        GroupsJob(in_worker=conf.cluster != "debug", start_method=start_method),
        jobs,
        payloads,
        [launch_dir] * len(jobs),
    )
    index = {id(job): k for k, job in enumerate(submitted)}
    log.info("Submitted %d submitit job(s) (%s): %s", len(submitted), conf.cluster,
             " ".join(str(job.job_id) for job in submitted))  # fmt: skip
    try:
        # The debug executor runs a job when its result is asked for.
        ending = (
            submitted
            if conf.cluster == "debug"
            else submitit.helpers.as_completed(submitted, poll_frequency=2)
        )
        for job in ending:
            groups = jobs[index[id(job)]]
            try:
                outcomes = job.result()
            except Exception as err:  # failed, cancelled, killed, out of requeues
                error = no_result_error(job, err)
                log.error("%s (stdout and stderr: %s)", error, job.paths.folder)
                outcomes = [[JobResult("FAILED", None, error)] * len(g) for g in groups]
            yield from zip(groups, outcomes, strict=True)
    except BaseException:
        for job in submitted:
            if not job.done():
                job.cancel(check=False)
        raise
