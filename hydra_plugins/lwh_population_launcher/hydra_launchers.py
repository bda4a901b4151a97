"""Hydra's joblib and submitit launchers, one run per job, made safe for lwh's runs.

``hydra/launcher=lwh_joblib``, ``lwh_submitit_local`` and ``lwh_submitit_slurm`` take the
keys and defaults of Hydra's ``joblib``, ``submitit_local`` and ``submitit_slurm`` (their
dataclasses; lwh's differing defaults are set below) and run the jobs the same way, with
three differences:

- The MLflow store and experiment of the jobs are created before any job starts, whatever
  the sweeper (the grid sweeper does it too): jobs that open a new sqlite store at once
  race on its schema, and one of them fails.
- A job that exits (run.py exits with status 2 on a bad config) fails alone, with the
  error it exited on. Hydra's launchers let the ``SystemExit`` through, which ends the whole
  multirun (joblib) or loses the job's result.
- A submitit job that ends without a result (killed, cancelled, out of requeues) fails
  only its own run; the others' results are still collected. Hydra's submitit launcher
  raises at the first such job.

Each job's log ends with its process's thread pools (``jobenv.thread_report``).
"""

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus
from hydra.types import HydraContext, TaskFunction
from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf
from hydra_plugins.hydra_joblib_launcher.joblib_launcher import JoblibLauncher
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf, LocalQueueConf, SlurmQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import LocalLauncher, SlurmLauncher
from omegaconf import DictConfig, OmegaConf

from .jobenv import THREAD_VARS, cap_thread_env, prepare_tracking_stores, thread_report
from .submitit_backend import no_result_error
from .sweep_jobs import shown

log = logging.getLogger(__name__)

_HERE = "hydra_plugins.lwh_population_launcher.hydra_launchers"


class JobTask:
    """The task function as a job runs it: a ``SystemExit`` with a non-zero status becomes
    the job's error (the ``ConfigError`` run.py exited on, when there is one), and the job
    logs its thread pools at the end."""

    def __init__(self, task_function: TaskFunction) -> None:
        self.task_function = task_function

    def __call__(self, cfg: DictConfig) -> Any:
        try:
            return self.task_function(cfg)
        except SystemExit as exit_:
            if exit_.code in (None, 0):
                return None
            cause = exit_.__context__  # run.py: sys.exit(2) while handling a ConfigError
            if isinstance(cause, Exception):
                raise cause from None
            raise RuntimeError(f"the job exited with status {exit_.code}") from None
        finally:
            log.info("%s", thread_report())


class _LwhLaunch:
    """What the three launchers add to Hydra's: the task wrapped, stores prepared."""

    config: DictConfig | None
    hydra_context: HydraContext | None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        super().setup(hydra_context=hydra_context, task_function=JobTask(task_function), config=config)  # type: ignore[misc]

    def _before_launch(self, job_overrides: Sequence[Sequence[str]]) -> None:
        assert self.hydra_context is not None and self.config is not None
        loader = self.hydra_context.config_loader
        cfgs = (loader.load_sweep_config(self.config, list(o)) for o in job_overrides)
        prepare_tracking_stores(cfgs, Path(os.getcwd()))
        cap_thread_env()  # the workers inherit it


class LwhJoblibLauncher(_LwhLaunch, JoblibLauncher):
    """``hydra/launcher=lwh_joblib``: Hydra's joblib launcher (loky processes here)."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        self._before_launch(job_overrides)
        return super().launch(job_overrides, initial_job_idx)


class _LwhSubmitit(_LwhLaunch):
    """Hydra's submitit launcher's ``launch``, collecting every job's result."""

    _EXECUTOR: str
    params: dict[str, Any]

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import submitit

        assert self.config is not None
        self._before_launch(job_overrides)
        # The executor as Hydra's submitit launcher builds it.
        params = dict(self.params)
        init = {"folder": params.pop("submitit_folder")}
        if "max_num_timeout" in params:
            init[f"{self._EXECUTOR}_max_num_timeout"] = params.pop("max_num_timeout")
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, **init)
        generic = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(
            **{k if k in generic else f"{self._EXECUTOR}_{k}": v for k, v in params.items()}
        )
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info(f"Submitit '{self._EXECUTOR}' sweep output dir : {sweep_dir}")
        job_params = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            log.info(f"\t#{idx} : {' '.join(shown(overrides))}")
            job_params.append(
                (list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state())
            )
        jobs = executor.map_array(self, *zip(*job_params, strict=True))
        returns = []
        for (overrides, *_), job in zip(job_params, jobs, strict=True):
            try:
                returns.append(job.results()[0])
            except Exception as err:  # no result: killed, cancelled, out of requeues
                ret = JobReturn(overrides=overrides)
                ret.status, ret.return_value = JobStatus.FAILED, no_result_error(job, err)
                log.error("%s (its stdout and stderr: %s)", ret._return_value, job.paths.folder)
                returns.append(ret)
        return returns


class LwhSubmititLocalLauncher(_LwhSubmitit, LocalLauncher):
    """``hydra/launcher=lwh_submitit_local``: Hydra's submitit launcher, jobs as local processes."""


class LwhSubmititSlurmLauncher(_LwhSubmitit, SlurmLauncher):
    """``hydra/launcher=lwh_submitit_slurm``: Hydra's submitit launcher on SLURM."""


def _thread_setup() -> list[str]:
    return [f"export {' '.join(f'{v}=1' for v in THREAD_VARS)}"]


@dataclass
class LwhJoblibConf(JobLibLauncherConf):
    """Hydra's joblib keys. ``n_jobs: -1`` is loky's ``cpu_count()``: the cores this process
    may use (affinity and cgroup quota)."""

    _target_: str = f"{_HERE}.LwhJoblibLauncher"


@dataclass
class LwhSubmititLocalConf(LocalQueueConf):
    """Hydra's submitit_local keys; a job is killed after ``timeout_min`` (Hydra's 60 is
    shorter than a full run)."""

    _target_: str = f"{_HERE}.LwhSubmititLocalLauncher"
    timeout_min: int = 240
    cpus_per_task: int | None = 1


@dataclass
class LwhSubmititSlurmConf(SlurmQueueConf):
    """Hydra's submitit_slurm keys with lwh's defaults: one core and 4 GB per run, 4 h,
    requeued after a time-out (the run resumes from its checkpoint), thread caps."""

    _target_: str = f"{_HERE}.LwhSubmititSlurmLauncher"
    timeout_min: int = 240
    cpus_per_task: int | None = 1
    mem_gb: int | None = 4
    max_num_timeout: int = 3
    setup: list[str] | None = field(default_factory=_thread_setup)


_store = ConfigStore.instance()
_store.store(group="hydra/launcher", name="lwh_joblib", node=LwhJoblibConf, provider="lwh")
_store.store(group="hydra/launcher", name="lwh_submitit_local", node=LwhSubmititLocalConf, provider="lwh")
_store.store(group="hydra/launcher", name="lwh_submitit_slurm", node=LwhSubmititSlurmConf, provider="lwh")
