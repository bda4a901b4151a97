"""``hydra/launcher=population``: a multirun's jobs trained as populations.

The jobs of a multirun that differ only in ``seed``, ``sigma_h`` and ``beta`` are grouped
into populations of at most ``max_members`` runs, each trained in one process by
``lwh.train.train_population``. Jobs that cannot share (another algorithm, prior, reward,
env or budget, or a config that does not validate) form groups of their own.

Where the groups run is the ``backend``:

- ``local`` (default): in ``processes`` worker processes here (default: one per core, one
  thread each). With fewer groups than processes, the largest groups are halved until every
  process has one. The workers fork from a server that imported the training code once
  (``start_method``, :data:`START_METHODS`).
- ``submitit``: as submitit jobs (``hydra.launcher.submitit``: a SLURM cluster, or local
  processes to try it out; ``submitit_backend``). A job of ``cpus_per_task`` cores trains
  that many groups, one process each; groups are halved only to fill a job's cores, never to
  the cores of the machine that launches, and ``processes`` is not used.

Each job keeps the output directory, ``.hydra/`` files and log file it would get from the
basic launcher. The multirun ends with a per-job summary; a failed job fails the multirun
(after all groups ran).

This launcher runs lwh training jobs (``run.py``'s task); ``hydra/launcher=basic`` runs any
task one job after another.
"""

import contextlib
import copy
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import (
    JobReturn,
    JobStatus,
    _save_config,
    configure_log,
    filter_overrides,
    setup_globals,
)
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from .jobenv import cap_thread_env, thread_report
from .submitit_backend import SubmititConf, run_on_submitit

log = logging.getLogger(__name__)

#: Where the groups train: worker processes here, or submitit jobs.
BACKENDS = ("local", "submitit")
#: How worker processes start. ``forkserver``: forked from a server process that imported
#: the training code once (a worker starts in ~0.1 s, not the ~3 s of importing torch and
#: MLflow); ``spawn``: a fresh interpreter each.
START_METHODS = ("forkserver", "spawn")
#: What the fork server imports before it forks any worker (it imports the training code,
#: and logs a warning instead of failing if that fails).
FORKSERVER_PRELOAD = "hydra_plugins.lwh_population_launcher.preload"


@dataclass
class PopulationLauncherConf:
    """``hydra.launcher.*``: the population launcher's settings."""

    _target_: str = "hydra_plugins.lwh_population_launcher.population_launcher.PopulationLauncher"
    #: Most runs in one population.
    max_members: int = 16
    #: Worker processes (backend=local); null: the machine's cores.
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


@dataclass
class _PreparedJob:
    idx: int
    overrides: list[str]
    cfg: DictConfig  # the task's config (no hydra node)
    hydra_cfg: DictConfig
    output_dir: Path
    log_name: str


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def plan_groups(keys: list[str | None], max_members: int, processes: int) -> list[list[int]]:
    """Job indices grouped into populations.

    Jobs with the same key (None: cannot share) go together, at most ``max_members`` per
    group, in job order; then, while there are fewer groups than ``processes``, the
    largest group is halved.
    """
    if max_members < 1:
        raise ValueError(f"hydra.launcher.max_members={max_members} must be >= 1")
    if processes < 1:
        raise ValueError(f"hydra.launcher.processes={processes} must be >= 1")
    by_key: dict[str, list[int]] = {}
    groups: list[list[int]] = []
    for i, key in enumerate(keys):
        if key is None:
            groups.append([i])
        else:
            by_key.setdefault(key, []).append(i)
    for members in by_key.values():
        groups += [members[j : j + max_members] for j in range(0, len(members), max_members)]
    return _fill(groups, processes)


def _fill(groups: list[list[int]], slots: int) -> list[list[int]]:
    """Halve the largest group while there are fewer groups than ``slots``."""
    groups = list(groups)
    while len(groups) < slots:
        largest = max(groups, key=len, default=[])
        if len(largest) < 2:
            break
        half = (len(largest) + 1) // 2
        groups.remove(largest)
        groups += [largest[:half], largest[half:]]
    return sorted(groups, key=lambda g: g[0])


def plan_jobs(keys: list[str | None], max_members: int, per_job: int) -> list[list[list[int]]]:
    """Groups (as :func:`plan_groups` makes them, without halving) packed into jobs of
    ``per_job`` groups, a job's cores; a job left with fewer groups than cores halves its
    largest to fill them."""
    if per_job < 1:
        raise ValueError(f"hydra.launcher.submitit.cpus_per_task={per_job} must be >= 1")
    groups = plan_groups(keys, max_members, processes=1)
    return [_fill(groups[j : j + per_job], per_job) for j in range(0, len(groups), per_job)]


def _train_group(
    jobs: list[tuple[DictConfig, str, list[str], str]], launch_dir: str, in_worker: bool
) -> list[tuple[str, float | None, BaseException | None]]:
    """Train one group (in a worker process or here): (status, success rate, error) per job.
    Each job's log ends with the process's thread pools as the group trained
    (:func:`~.jobenv.thread_report`)."""
    if in_worker:
        cap_thread_env()  # before numpy and torch load (spawn; a fork server's are loaded)
    from lwh.train import Job, train_population

    if in_worker:
        logging.basicConfig(
            level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s", force=True
        )
    root = logging.getLogger()
    handlers = []
    for _, run_dir, _, log_name in jobs:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(Path(run_dir) / log_name)
        handler.setFormatter(logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"))
        root.addHandler(handler)
        handlers.append(handler)
    try:
        outcomes = train_population(
            [Job(cfg, Path(run_dir), overrides, reuse=True) for cfg, run_dir, overrides, _ in jobs],
            Path(launch_dir),
        )
        log.info("%s", thread_report())
    finally:
        for handler in handlers:
            root.removeHandler(handler)
            handler.close()
    return [_as_result(o) for o in outcomes]


def _as_result(o: Any) -> tuple[str, float | None, BaseException | None]:
    """An ``lwh.train.Outcome`` as (status, success rate, picklable error); a run that
    finished in an earlier sweep is SKIPPED."""
    rate = o.result["eval/success_rate"] if o.result else None
    error = o.error
    if o.skipped == "running elsewhere":
        error = RuntimeError(f"another process trains this run now ({o.run_dir})")
    status = "SKIPPED" if o.skipped == "finished before" else o.status
    if error is not None and not _picklable(error):
        error = RuntimeError(f"{type(error).__name__}: {error}")
    return status, rate, error


def default_start_method() -> str:
    """``forkserver`` where the platform has it, else ``spawn``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def _check_start_method(start_method: str) -> str:
    available = [m for m in START_METHODS if m in multiprocessing.get_all_start_methods()]
    if start_method not in available:
        raise ValueError(
            f"hydra.launcher.start_method={start_method!r} must be one of {', '.join(available)} "
            "(or null: the first of them)"
        )
    return start_method


def _worker_main(payload: list, launch_dir: str, conn: Any, env: dict[str, str] | None = None) -> None:
    """A worker process: train one group, send its outcomes, exit. Ctrl-C is the parent's
    to handle (it stops the workers with SIGTERM, which ends their runs KILLED).

    ``env`` is the launcher's environment when it started this worker: a fork server's
    worker would otherwise have the server's, from when the server started (its
    ``sys.path`` and working directory multiprocessing sends itself)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if env is not None:
        os.environ.clear()
        os.environ.update(env)
    try:
        conn.send(_train_group(payload, launch_dir, in_worker=True))
    except KeyboardInterrupt:  # SIGTERM from the parent: the runs already ended KILLED
        conn.send([("KILLED", None, RuntimeError("stopped by the launcher"))] * len(payload))
    finally:
        conn.close()


def run_in_processes(
    payloads: list[list],
    launch_dir: str,
    workers: int,
    groups: list[list[int]],
    start_method: str | None = None,
) -> Iterator[tuple[list[int], list]]:
    """Each group in a process of its own, at most ``workers`` at a time; yields (group,
    outcomes) as they end. A process that dies fails its own jobs only. On Ctrl-C the
    running processes are stopped (their runs end KILLED), the waiting groups never start,
    and KeyboardInterrupt is raised again. ``start_method``: see :data:`START_METHODS`
    (None: :func:`default_start_method`)."""
    method = _check_start_method(start_method or default_start_method())
    context = multiprocessing.get_context(method)
    cap_thread_env()  # before the fork server starts: its BLAS and OpenMP read it once
    if method == "forkserver":
        context.set_forkserver_preload([FORKSERVER_PRELOAD])  # no effect once the server runs
    pending = list(zip(groups, payloads, strict=True))
    # Each worker's pipe, not its sentinel, tells that it ended: it alone holds the pipe's
    # other end, whereas a fork server that dies would fire every sentinel at once.
    running: dict[Any, tuple[Any, list[int]]] = {}  # pipe -> (process, group)
    try:
        while pending or running:
            while pending and len(running) < workers:
                group, payload = pending.pop(0)
                recv, send = context.Pipe(duplex=False)
                env = dict(os.environ) if method == "forkserver" else None
                proc = context.Process(target=_worker_main, args=(payload, launch_dir, send, env))
                proc.start()
                send.close()
                running[recv] = (proc, group)
            for recv in multiprocessing.connection.wait(list(running)):
                proc, group = running.pop(recv)
                outcome = None
                with contextlib.suppress(EOFError, OSError):
                    outcome = recv.recv()  # EOF: the worker died before it sent anything
                recv.close()
                proc.join()
                if outcome is None:
                    error = RuntimeError(f"its worker process exited with code {proc.exitcode}")
                    outcome = [("FAILED", None, error)] * len(group)
                yield group, outcome
    except BaseException:
        for proc, _ in running.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGTERM)  # the run loop ends its runs KILLED
        for recv, (proc, _) in running.items():
            proc.join(timeout=60)
            if proc.is_alive():
                proc.kill()
            recv.close()
        raise


def _shown(overrides: Sequence[str]) -> list[str]:
    """A job's overrides as the log shows them (without hydra.* and the sweep's record)."""
    return [o for o in filter_overrides(overrides) if not o.startswith("sweep.")]


def _picklable(err: BaseException) -> bool:
    import pickle

    try:
        pickle.loads(pickle.dumps(err))
    except Exception:
        return False
    return True


class PopulationLauncher(Launcher):
    """Runs a multirun's jobs as populations (see the module's docstring)."""

    def __init__(
        self,
        max_members: int = 16,
        processes: int | None = None,
        backend: str = "local",
        submitit: Any = None,
        start_method: str | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"hydra.launcher.backend={backend!r} must be one of {', '.join(BACKENDS)}")
        self.start_method = _check_start_method(start_method or default_start_method())
        if OmegaConf.is_config(submitit):  # resolved here, where ${hydra.sweep.dir} is known
            submitit = OmegaConf.to_container(submitit, resolve=True)
        self.max_members = max_members
        self.processes = processes
        self.backend = backend
        self.submitit = SubmititConf(**submitit) if isinstance(submitit, dict) else submitit or SubmititConf()
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        """Keep what ``launch`` needs."""
        self.config = config
        self.hydra_context = hydra_context
        self.task_function = task_function

    def _prepare(self, idx: int, overrides: Sequence[str]) -> _PreparedJob:
        """A job's config, output directory and ``.hydra/`` files, as Hydra's ``run_job``
        makes them."""
        assert self.hydra_context is not None and self.config is not None
        config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
        with open_dict(config):
            config.hydra.job.id = idx
            config.hydra.job.num = idx
        HydraConfig.instance().set_config(config)
        output_dir = Path(str(config.hydra.sweep.dir)) / str(config.hydra.sweep.subdir)
        with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
            config.hydra.runtime.output_dir = str(output_dir.resolve())
        HydraConfig.instance().set_config(config)
        task_cfg = copy.deepcopy(config)
        with read_write(task_cfg), open_dict(task_cfg):
            del task_cfg["hydra"]
        hydra_cfg = copy.deepcopy(HydraConfig.instance().cfg)
        output_dir.mkdir(parents=True, exist_ok=True)
        if config.hydra.output_subdir is not None:
            hydra_output = output_dir / str(config.hydra.output_subdir)
            _save_config(task_cfg, "config.yaml", hydra_output)
            _save_config(hydra_cfg, "hydra.yaml", hydra_output)
            _save_config(config.hydra.overrides.task, "overrides.yaml", hydra_output)
        task_overrides = OmegaConf.to_container(config.hydra.overrides.task)
        assert isinstance(task_overrides, list)
        return _PreparedJob(
            idx,
            [str(o) for o in task_overrides],
            task_cfg,
            hydra_cfg,
            output_dir,
            f"{config.hydra.job.name}.log",
        )

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        """Train the jobs as populations; one JobReturn per job, in order."""
        setup_globals()
        assert self.config is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        jobs = [self._prepare(initial_job_idx + i, o) for i, o in enumerate(job_overrides)]
        launch_dir = os.getcwd()
        # Each job validated and its earlier runs looked up once: a re-run sweep's runs that
        # finished before (or train elsewhere now) are settled, so the populations re-form
        # from the unfinished runs.
        from lwh.train import Job, plan

        planned = plan(
            [Job(j.cfg, j.output_dir, j.overrides, reuse=True) for j in jobs],
            Path(launch_dir),
            prepare_stores=True,
        )
        results = {i: _as_result(o) for i, o in planned.settled.items()}
        population_of = {i: n for n, group in enumerate(planned.populations) for i in group}
        todo = sorted(population_of)
        if results:
            log.info("%d of %d jobs finished before (or train elsewhere now)", len(results), len(jobs))
        todo_keys: list[str | None] = [str(population_of[i]) for i in todo]
        cap_thread_env()  # the workers and submitit jobs inherit it
        if self.backend == "submitit":
            if self.processes is not None:
                log.warning("hydra.launcher.processes is not used with backend=submitit: "
                            "a job trains submitit.cpus_per_task populations at once")  # fmt: skip
            planned = plan_jobs(todo_keys, self.max_members, self.submitit.cpus_per_task)
            job_groups = [[[todo[k] for k in g] for g in job] for job in planned]
            groups = [g for job in job_groups for g in job]
            where = (
                f"in {len(job_groups)} submitit job(s) "
                f"({self.submitit.cluster}, {self.submitit.cpus_per_task} core(s) each)"
            )
        else:
            processes = self.processes if self.processes is not None else available_cores()
            groups = [[todo[k] for k in g] for g in plan_groups(todo_keys, self.max_members, processes)]
            workers = min(processes, len(groups))
            where = f"on {workers} process(es)"
        if todo:
            log.info(
                "Launching %d jobs as %d population(s) (sizes %s) %s",
                len(todo), len(groups), ",".join(str(len(g)) for g in groups), where,
            )  # fmt: skip
        else:
            log.info("Nothing to launch: every job finished before (or trains elsewhere now)")
        for group_no, group in enumerate(groups):
            for i in group:
                log.info(
                    "\t#%d (population %d): %s",
                    jobs[i].idx,
                    group_no,
                    " ".join(_shown(jobs[i].overrides)),
                )

        def payload(group: list[int]) -> list:
            return [(jobs[i].cfg, str(jobs[i].output_dir.resolve()), jobs[i].overrides, jobs[i].log_name)
                    for i in group]  # fmt: skip

        t0 = time.perf_counter()
        if self.backend == "submitit":
            job_payloads = [[payload(g) for g in job] for job in job_groups]
            ended = run_on_submitit(self.submitit, job_groups, job_payloads, launch_dir, self.start_method)
        elif workers == 1:
            ended = ((g, _train_group(payload(g), launch_dir, in_worker=False)) for g in groups)
        else:
            payloads = [payload(g) for g in groups]
            ended = run_in_processes(payloads, launch_dir, workers, groups, self.start_method)
        for group, outcome in ended:
            for i, r in zip(group, outcome, strict=True):
                results[i] = r
        wall = time.perf_counter() - t0
        returns = []
        for i, job in enumerate(jobs):
            status, rate, error = results[i]
            ret = JobReturn(
                overrides=job.overrides,
                cfg=job.cfg,
                hydra_cfg=job.hydra_cfg,
                working_dir=launch_dir,
                task_name=str(job.hydra_cfg.hydra.job.name),
            )
            if status in ("FINISHED", "SKIPPED"):  # SKIPPED: it finished in an earlier sweep
                ret.status, ret.return_value = JobStatus.COMPLETED, rate
            else:
                ret.status = JobStatus.FAILED
                ret.return_value = error if error is not None else RuntimeError(f"job ended {status}")
            returns.append(ret)
        self._summary(jobs, results, groups, wall)
        return returns

    @staticmethod
    def _summary(jobs: list[_PreparedJob], results: dict, groups: list[list[int]], wall: float) -> None:
        failed = sum(1 for s, _, _ in results.values() if s not in ("FINISHED", "SKIPPED"))
        lines = [
            f"multirun summary: {len(jobs)} jobs, {len(groups)} population(s), {wall:.0f} s, {failed} failed"
        ]
        for i, job in enumerate(jobs):
            status, rate, error = results[i]
            what = (
                f"success {rate:.2f}"
                if rate is not None
                else str(error).splitlines()[0][:160]
                if error
                else ""
            )
            args = " ".join(_shown(job.overrides))
            lines.append(f"  #{job.idx} {status:8s} {args}: {what}  [{job.output_dir}]")
        log.info("\n".join(lines))
