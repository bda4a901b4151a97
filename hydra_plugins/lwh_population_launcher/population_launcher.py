"""``hydra/launcher=population``: a multirun's jobs trained as populations.

The jobs of a multirun that differ only in ``seed``, ``sigma_h`` and ``beta`` are grouped
into populations of at most ``max_members`` runs, each trained in one process by
``lwh.train.train_population``. Jobs that cannot share (another algorithm, prior, reward,
env or budget, or a config that does not validate) form groups of their own.

Where the groups run is the ``backend``:

- ``local`` (default): in ``processes`` worker processes here (default: one per core, one
  thread each). With fewer groups than processes, the largest groups are halved until every
  process has one. Jobs that train on CUDA (``engine=torch engine.device=cuda``, or
  ``engine=auto`` on a GPU machine) form groups of up to 128 by default and run one process
  per GPU, each worker seeing its own GPU (``CUDA_VISIBLE_DEVICES``); a job pinned to
  ``cuda:N`` runs there, one process at a time. The workers fork from a server that
  imported the training code once (``start_method``, :data:`START_METHODS`).
- ``submitit``: as submitit jobs (``hydra.launcher.submitit``: a SLURM cluster, or local
  processes to try it out; ``submitit_backend``). A job of ``cpus_per_task`` cores trains
  that many groups, one process each; groups are halved only to fill a job's cores, never to
  the cores of the machine that launches, and ``processes`` is not used.

The launcher plans, ``lwh.train`` trains: the jobs are planned once, here
(``lwh.train.plan``: each validated, its earlier runs looked up and its checkpoint found);
jobs that need not train (finished before, training elsewhere, a bad config) are answered
here at once. Every job runs through Hydra's ``run_job`` with the real task function, so job
callbacks, ``hydra.job.env_set``, ``.hydra/`` files and JobReturns are Hydra's; a population's
jobs wait in ``lwh.train``'s population gate and train together (``group_run``). Jobs that
differ in ``env_set`` (or, with ``hydra.job.chdir``, in working directory) never share a
population. The multirun ends with a per-job summary; a failed job fails the multirun (after
all groups ran).

A task that is not lwh's (its config is not conf/config.yaml's schema) runs job by job, each
job in a process of its own, as it would under any launcher.
"""

# lwh itself (torch, MLflow) is imported where it is used: Hydra's plugin scan imports this
# module in every Hydra app of the environment.
import logging
import os
import time
from collections.abc import Collection, Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, JobStatus, configure_log, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from .group_run import Group, run_group, run_settled
from .jobenv import cap_thread_env
from .launcher_log import attach_launcher_log, detach_launcher_log
from .processes import START_METHODS, check_start_method, default_start_method, run_in_processes, ship
from .submitit_backend import SubmititConf, run_on_submitit
from .sweep_jobs import JobResult, SweepJob, SweepPlan, failed_return, plan_sweep, shown, sweep_job

log = logging.getLogger(__name__)

__all__ = [
    "BACKENDS",
    "START_METHODS",
    "PopulationLauncher",
    "PopulationLauncherConf",
    "available_cores",
    "default_start_method",
    "plan_groups",
    "plan_jobs",
    "run_in_processes",
]

#: Where the groups train: worker processes here, or submitit jobs.
BACKENDS = ("local", "submitit")


@dataclass
class PopulationLauncherConf:
    """``hydra.launcher.*``: the population launcher's settings."""

    _target_: str = "hydra_plugins.lwh_population_launcher.population_launcher.PopulationLauncher"
    #: Most runs in one population; null: 16, or 128 where the jobs train on CUDA.
    max_members: int | None = None
    #: Worker processes (backend=local); null: the machine's cores, or one per GPU where the
    #: jobs train on CUDA.
    processes: int | None = None
    #: ``local``: worker processes on this machine; ``submitit``: one submitit job per
    #: ``submitit.cpus_per_task`` groups.
    backend: str = "local"
    #: The jobs' cluster and resources (backend=submitit).
    submitit: SubmititConf = field(default_factory=SubmititConf)
    #: How worker processes start: ``forkserver`` or ``spawn``; null: forkserver where the
    #: platform has it (not Windows), else spawn.
    start_method: str | None = None


ConfigStore.instance().store(
    group="hydra/launcher", name="population", node=PopulationLauncherConf, provider="lwh"
)


#: ``max_members`` by default on the CPU and on a GPU (where a population of K members costs
#: about what one member does until the device fills).
CPU_MAX_MEMBERS, GPU_MAX_MEMBERS = 16, 128


def gpu_placement(devices: Sequence[str], gpus: int) -> tuple[bool, list[str] | None]:
    """Whether jobs on these engine devices (their resolved ``engine.device``, one per job;
    ``cpu`` or ``cuda:N``) train on CUDA, and the GPUs the worker processes take in turn
    (``CUDA_VISIBLE_DEVICES`` values; None: leave the devices as the jobs name them).

    Jobs on ``cuda:0`` (``engine.device=cuda`` or ``auto``) are spread over the ``gpus``
    GPUs, one worker process each; jobs pinned to another index keep it."""
    on_gpu = bool(devices) and all(d.startswith("cuda") for d in devices)
    if not on_gpu or gpus <= 1 or any(d != "cuda:0" for d in devices):
        return on_gpu, None
    return on_gpu, [str(i) for i in range(gpus)]


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def plan_groups(
    keys: Sequence[Hashable | None], max_members: int, processes: int, whole: Collection[int] = ()
) -> list[list[int]]:
    """Job indices grouped into populations.

    Jobs with the same key (None: cannot share) go together, at most ``max_members`` per
    group, in job order; then, while there are fewer groups than ``processes``, the
    largest group is halved, except a group of jobs in ``whole`` (PBT populations).
    """
    from lwh.train.grouping import form_groups

    from .packing import fill

    if processes < 1:
        raise ValueError(f"hydra.launcher.processes={processes} must be >= 1")
    return fill(form_groups(keys, max_members), processes, lambda group: group[0] in whole)


def plan_jobs(
    keys: Sequence[Hashable | None], max_members: int, per_job: int, whole: Collection[int] = ()
) -> list[list[list[int]]]:
    """Groups (as :func:`plan_groups` makes them, without halving) packed into jobs of
    ``per_job`` groups, a job's cores; a job left with fewer groups than cores halves its
    largest to fill them."""
    from lwh.train.grouping import form_groups

    from .packing import pack

    if per_job < 1:  # before the groups are formed: the error names the setting
        raise ValueError(f"hydra.launcher.submitit.cpus_per_task={per_job} must be >= 1")
    return pack(form_groups(keys, max_members), per_job, lambda group: group[0] in whole)


def _end_abandoned(
    group: list[int], group_results: list[JobResult], planned: SweepPlan, launch_dir: str
) -> None:
    """A group whose process died (killed -9, the OOM killer, a cluster's memory limit) left
    its tracked runs RUNNING: end them FAILED, with the error the launcher saw as their
    failure tag."""
    from lwh.train.reuse import fail_abandoned_members

    dead = [i for i, r in zip(group, group_results, strict=True) if r.ret is None and r.status == "FAILED"]
    members = [planned.members[i] for i in dead if i in planned.members]
    if not members:
        return
    from lwh.tracking.tags import PROCESS_DIED

    reason = f"{PROCESS_DIED}{_error(group_results[group.index(dead[0])])}"
    ended = fail_abandoned_members(members, Path(launch_dir), reason)
    if ended:
        log.warning("ended %d run(s) left RUNNING by a process that died FAILED (%s)", ended, reason)


class PopulationLauncher(Launcher):
    """Runs a multirun's jobs as populations (see the module's docstring)."""

    def __init__(
        self,
        max_members: int | None = None,
        processes: int | None = None,
        backend: str = "local",
        submitit: Any = None,
        start_method: str | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"hydra.launcher.backend={backend!r} must be one of {', '.join(BACKENDS)}")
        self.start_method = check_start_method(start_method or default_start_method())
        if OmegaConf.is_config(submitit):  # resolved here, where ${hydra.sweep.dir} is known
            submitit = OmegaConf.to_container(submitit, resolve=True)
        self.max_members = max_members
        self.processes = processes
        self.backend = backend
        self.submitit = SubmititConf(**submitit) if isinstance(submitit, dict) else submitit or SubmititConf()
        self._gpus: list[str] | None = None
        self._on_gpu = False
        self._launcher_log: logging.Handler | None = None
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        """Keep what ``launch`` needs."""
        self.config = config
        self.hydra_context = hydra_context
        self.task_function = task_function

    def _configure_log(self) -> None:
        """Hydra's logging for the launcher, and every line also in the sweep's launcher log
        (``multirun.log``)."""
        assert self.config is not None
        if self._launcher_log is not None:
            detach_launcher_log(self._launcher_log)
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        self._launcher_log = attach_launcher_log(str(self.config.hydra.sweep.dir))

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        """Run the jobs, as populations where they are lwh's; one JobReturn per job, in order."""
        setup_globals()
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        self._configure_log()
        jobs = [
            sweep_job(self.hydra_context, self.config, initial_job_idx + i, list(o))
            for i, o in enumerate(job_overrides)
        ]
        launch_dir = os.getcwd()
        # A re-run sweep's runs that finished before (or train elsewhere now) are settled,
        # so the populations re-form from the unfinished runs.
        planned = plan_sweep(jobs, Path(launch_dir))
        if planned.settled:
            log.info("%d of %d jobs finished before (or train elsewhere now, or cannot start)",
                     len(planned.settled), len(jobs))  # fmt: skip
        results: dict[int, JobResult] = {}
        for i, outcome in planned.settled.items():  # answered here, at once
            results[i] = run_settled(jobs[i], outcome, self.task_function, self.hydra_context, launch_dir)
            self._configure_log()
        t0 = time.perf_counter()
        groups = self._run_groups(jobs, planned, launch_dir, results)
        self._summary(jobs, results, groups, time.perf_counter() - t0)
        returns = []
        for i, job in enumerate(jobs):
            r = results[i]
            returns.append(r.ret if r.ret is not None else failed_return(job, _error(r), launch_dir))
        if self._launcher_log is not None:
            detach_launcher_log(self._launcher_log)
            self._launcher_log = None
        return returns

    def _groups(self, planned: SweepPlan) -> tuple[list[list[list[int]]], str]:
        """The groups to run, as jobs of groups (one group each, backend=local), and where."""
        todo = sorted([*planned.members, *planned.foreign])
        keys = [planned.keys.get(i) for i in todo]
        # A PBT population acts within itself: it is not halved to fill the cores.
        whole = {k for k, i in enumerate(todo) if i in planned.members and planned.members[i].s.pbt.interval}
        on_gpu, self._gpus = self._placement(planned)
        self._on_gpu = on_gpu
        max_members = self.max_members or (GPU_MAX_MEMBERS if on_gpu else CPU_MAX_MEMBERS)
        if self.backend == "submitit":
            if self.processes is not None:
                log.warning("hydra.launcher.processes is not used with backend=submitit: "
                            "a job trains submitit.cpus_per_task populations at once")  # fmt: skip
            packed = plan_jobs(keys, max_members, self.submitit.cpus_per_task, whole)
            where = (
                f"in {len(packed)} submitit job(s) "
                f"({self.submitit.cluster}, {self.submitit.cpus_per_task} core(s) each)"
            )
        else:
            processes = self._processes(on_gpu)
            packed = [[g] for g in plan_groups(keys, max_members, processes, whole)]
            where = f"on {min(processes, len(packed))} process(es)"
            if on_gpu:
                where += f" on {len(self._gpus) if self._gpus else 1} GPU(s)"
        return [[[todo[k] for k in g] for g in job] for job in packed], where

    def _placement(self, planned: SweepPlan) -> tuple[bool, list[str] | None]:
        """Whether the training jobs run on CUDA, and the GPUs their workers take in turn."""
        from lwh.engine import cuda_devices

        devices = [m.s.engine.device for m in planned.members.values()]
        return gpu_placement(devices, len(cuda_devices()) if devices else 0)

    def _processes(self, on_gpu: bool) -> int:
        """Worker processes (backend=local): the setting, or one per GPU or per core."""
        if self.processes is not None:
            return self.processes
        if on_gpu:
            return len(self._gpus) if self._gpus else 1
        return available_cores()

    def _run_groups(
        self, jobs: list[SweepJob], planned: SweepPlan, launch_dir: str, results: dict[int, JobResult]
    ) -> list[list[int]]:
        """Run every group that trains (or is not lwh's); their results into ``results``."""
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        packed, where = self._groups(planned)
        groups = [g for job in packed for g in job]
        if groups:
            sizes = ",".join(str(len(g)) for g in groups)
            log.info("Launching %d jobs as %d population(s) (sizes %s) %s",
                     sum(map(len, groups)), len(groups), sizes, where)  # fmt: skip
        else:
            log.info("Nothing to launch: every job finished before (or trains elsewhere now)")
        for n, group in enumerate(groups):
            for i in group:
                what = f"population {n}" if i in planned.members else "not an lwh training job"
                log.info("\t#%d (%s): %s", jobs[i].idx, what, " ".join(shown(jobs[i].overrides)))

        def of(group: list[int]) -> Group:
            members = [planned.members[i] for i in group] if group[0] in planned.members else None
            resume = members[0].resume_point if members else ()
            return Group(self.task_function, self.hydra_context, [jobs[i] for i in group], members, resume)  # type: ignore[arg-type]

        cap_thread_env()  # the workers and submitit jobs inherit it
        if self.backend == "submitit":
            payloads = [[ship(of(g)) for g in job] for job in packed]
            ended: Any = run_on_submitit(self.submitit, packed, payloads, launch_dir, self.start_method)
        elif (workers := min(self._processes(self._on_gpu), len(groups))) <= 1:
            ended = self._here(groups, of, launch_dir)
        else:
            payloads = [ship(of(g)) for g in groups]
            ended = run_in_processes(payloads, launch_dir, workers, groups, self.start_method, self._gpus)
        for group, group_results in ended:
            results.update(zip(group, group_results, strict=True))
            _end_abandoned(group, group_results, planned, launch_dir)
        return groups

    def _here(self, groups: list[list[int]], of: Any, launch_dir: str) -> Any:
        """The groups one after another in this process (one process: no worker needed)."""
        assert self.config is not None
        for group in groups:
            yield group, run_group(of(group), launch_dir, in_worker=False)
            self._configure_log()

    @staticmethod
    def _summary(
        jobs: list[SweepJob], results: dict[int, JobResult], groups: list[list[int]], wall: float
    ) -> None:
        failed = sum(1 for r in results.values() if not r.ok)
        lines = [
            f"multirun summary: {len(jobs)} jobs, {len(groups)} population(s), {wall:.0f} s, {failed} failed"
        ]
        for i, job in enumerate(jobs):
            r = results[i]
            error = _error(r) if not r.ok else None
            what = (
                f"success {r.rate:.2f}"
                if r.rate is not None
                else (str(error).splitlines() or [""])[0][:160]
                if error
                else ""
            )
            args = " ".join(shown(job.overrides))
            lines.append(f"  #{job.idx} {r.status:8s} {args}: {what}  [{job.output_dir}]")
        log.info("\n".join(lines))


def _error(r: JobResult) -> BaseException:
    """A failed job's error (its JobReturn's where it has one)."""
    if r.error is not None:
        return r.error
    if r.ret is not None and r.ret.status == JobStatus.FAILED:
        return r.ret._return_value
    return RuntimeError(f"job ended {r.status}")
