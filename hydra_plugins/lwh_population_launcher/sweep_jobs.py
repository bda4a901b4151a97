"""A multirun's jobs as the population launcher sees them before they run: each job's config
and output directory as Hydra's ``run_job`` will make them, its ``hydra.job.env_set``
(:class:`SweepJob`); the jobs planned once by ``lwh.train.plan`` (:func:`plan_sweep`); and
what a job's run gives back (:class:`JobResult`)."""

import copy
import os
import pickle
from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra import version
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus, env_override
from hydra.types import HydraContext
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

#: Where ``run_job`` finds a sweep job's output directory.
DIR_KEY, SUBDIR_KEY = "hydra.sweep.dir", "hydra.sweep.subdir"


@dataclass
class SweepJob:
    """One job of the multirun, composed as the basic launcher composes it."""

    idx: int
    config: DictConfig  # the whole config (hydra node included), as run_job takes it
    task_cfg: DictConfig  # without the hydra node: what the task function gets
    hydra_cfg: DictConfig
    overrides: list[str]
    output_dir: Path  # absolute
    env: dict[str, str]  # hydra.job.env_set, resolved
    chdir: bool  # hydra.job.chdir as run_job reads it

    @property
    def process_key(self) -> Hashable:
        """What jobs that train in one process must share: the environment ``run_job`` gives
        them (``env_set``) and, with ``hydra.job.chdir``, the working directory."""
        return (tuple(sorted(self.env.items())), str(self.output_dir) if self.chdir else None)


def sweep_job(hydra_context: HydraContext, config: DictConfig, idx: int, overrides: list[str]) -> SweepJob:
    """Job ``idx`` of the sweep: its config, with ``hydra.job.id``/``num`` and
    ``hydra.runtime.output_dir`` set as the basic launcher and ``run_job`` set them."""
    config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(config):
        config.hydra.job.id = idx
        config.hydra.job.num = idx
    hydra_config = HydraConfig.instance()
    before = hydra_config.cfg
    try:
        hydra_config.set_config(config)  # the ${hydra:...} resolvers read it
        output_dir = os.path.abspath(
            os.path.join(str(OmegaConf.select(config, DIR_KEY)), str(OmegaConf.select(config, SUBDIR_KEY)))
        )
        with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
            config.hydra.runtime.output_dir = output_dir
        hydra_config.set_config(config)
        hydra_cfg = copy.deepcopy(hydra_config.cfg)
        assert isinstance(hydra_cfg, DictConfig)
        env = {str(k): str(v) for k, v in hydra_cfg.hydra.job.env_set.items()}
        chdir = hydra_cfg.hydra.job.chdir
    finally:
        hydra_config.cfg = before
    task_cfg = copy.deepcopy(config)
    with read_write(task_cfg), open_dict(task_cfg):
        del task_cfg["hydra"]
    task_overrides = OmegaConf.to_container(config.hydra.overrides.task)
    assert isinstance(task_overrides, list)
    return SweepJob(
        idx,
        config,
        task_cfg,
        hydra_cfg,
        [str(o) for o in task_overrides],
        Path(output_dir),
        env,
        bool(chdir) if chdir is not None else not version.base_at_least("1.2"),
    )


@dataclass
class SweepPlan:
    """The jobs planned (positions in the sweep's job list): ``settled`` need not train
    (``lwh.train.Outcome``), ``members`` train (``lwh.train.Member``), with ``keys`` saying
    which may share a population (None: not a member); ``foreign`` are not lwh training jobs
    and run as they are, one at a time."""

    settled: dict[int, Any] = field(default_factory=dict)
    members: dict[int, Any] = field(default_factory=dict)
    keys: dict[int, Hashable] = field(default_factory=dict)
    foreign: list[int] = field(default_factory=list)


def plan_sweep(jobs: list[SweepJob], launch_dir: Path) -> SweepPlan:
    """Plan the lwh training jobs once (``lwh.train.plan``: validated, earlier runs looked up,
    checkpoints found, MLflow stores created), each under its own ``env_set`` (which can name
    the store); jobs with another ``env_set`` (or working directory) never share a population."""
    from lwh.train import Job, plan
    from lwh.train.plan import is_training_config

    out = SweepPlan()
    by_process: dict[Hashable, list[int]] = {}
    for i, job in enumerate(jobs):
        if is_training_config(job.task_cfg):
            by_process.setdefault(job.process_key, []).append(i)
        else:
            out.foreign.append(i)
    for n, idxs in enumerate(by_process.values()):
        with env_override(jobs[idxs[0]].env):
            planned = plan(
                [Job(jobs[i].task_cfg, jobs[i].output_dir, jobs[i].overrides, reuse=True) for i in idxs],
                launch_dir,
                prepare_stores=True,
            )
        out.settled.update({idxs[k]: o for k, o in planned.settled.items()})
        for p, population in enumerate(planned.populations):
            for k in population:
                out.members[idxs[k]] = planned.members[k]
                out.keys[idxs[k]] = (n, p)
    return out


@dataclass
class JobResult:
    """How a job ended, as the summary shows it, with the JobReturn ``run_job`` gave (None: it
    has none, its process died or was stopped; the launcher makes one)."""

    status: str  # FINISHED, SKIPPED, PRUNED, FAILED, KILLED, RUNNING; COMPLETED for a job not lwh's
    rate: float | None
    error: BaseException | None
    ret: JobReturn | None = None

    @property
    def ok(self) -> bool:
        """Whether the job counts as done (a run that finished before is)."""
        return self.status in ("FINISHED", "SKIPPED", "PRUNED", "COMPLETED")


def result_of(ret: JobReturn | None, answer: Any, raised: BaseException | None) -> JobResult:
    """A job's result from what ``run_job`` returned (or raised) and what the population gate
    answered its ``train`` (an ``lwh.train.Outcome``; None: it never asked)."""
    if raised is not None:  # run_job did not return: the group was stopped, or the task exited
        return JobResult("KILLED" if isinstance(raised, KeyboardInterrupt) else "FAILED", None, raised)
    assert ret is not None
    if answer is not None:
        status, rate, error = as_result(answer)
    elif ret.status == JobStatus.FAILED:
        status, rate, error = "FAILED", None, ret._return_value
    else:
        status, rate, error = "COMPLETED", None, None
    return JobResult(status, rate, error, ret)


def as_result(o: Any) -> tuple[str, float | None, BaseException | None]:
    """An ``lwh.train.Outcome`` as (status, success rate, error); a run that finished in an
    earlier sweep is SKIPPED."""
    rate = o.result["eval/success_rate"] if o.result else None
    error = o.error
    if o.skipped == "running elsewhere":
        error = RuntimeError(f"another process trains this run now ({o.run_dir})")
    from lwh.tune.prune import Pruned

    status = "SKIPPED" if o.skipped == "finished before" else o.status
    if o.skipped == "pruned before" or isinstance(error, Pruned):
        status = "PRUNED"  # a trial its study's pruner stopped: an end, not a failure
    return status, rate, error


def picklable(result: JobResult) -> JobResult:
    """The result with each error it holds made picklable (sent back from a worker)."""
    result.error = _picklable_error(result.error)
    if result.ret is not None and result.ret.status == JobStatus.FAILED:
        result.ret._return_value = _picklable_error(result.ret._return_value)
    return result


def _picklable_error(err: Any) -> Any:
    if not isinstance(err, BaseException):
        return err
    try:
        pickle.loads(pickle.dumps(err))
    except Exception:
        return RuntimeError(f"{type(err).__name__}: {err}")
    return err


def failed_return(job: SweepJob, error: BaseException, launch_dir: str) -> JobReturn:
    """A FAILED JobReturn for a job whose own is lost (its process died or was stopped)."""
    ret = JobReturn(
        overrides=job.overrides,
        cfg=job.task_cfg,
        hydra_cfg=job.hydra_cfg,
        working_dir=str(job.output_dir) if job.chdir else launch_dir,
        task_name=str(job.hydra_cfg.hydra.job.name),
    )
    ret.status, ret.return_value = JobStatus.FAILED, error
    return ret


def shown(overrides: list[str] | Any) -> list[str]:
    """A job's overrides as the log shows them (without hydra.* and the sweep's record)."""
    return [o for o in overrides if not o.startswith(("hydra.", "sweep."))]
