"""What every launcher gives a job: one thread per native pool, and an MLflow store that
exists before the jobs open it.

Thread pools: ``run.py`` sets ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` and
``MKL_NUM_THREADS`` to 1 (unless set) before numpy loads, and ``lwh.train`` sets torch's
threads (``train.torch_threads``, 1) and limits numpy's BLAS to one thread with threadpoolctl.
A launcher's workers inherit the variables: joblib's loky backend passes the parent's value
of each (and only where one is missing puts in ``cpu_count() // n_jobs``, which is more than
one when n_jobs is below the cores); submitit copies the environment into a local job and
sbatch exports it to a SLURM job. The launchers here set the variables again where they
start jobs, so the cap does not depend on the entry point, and each job logs what it ran
with (:func:`thread_report`).
"""

import json
import os
from collections.abc import Iterable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

#: Environment variables that size native thread pools (OpenMP, OpenBLAS, MKL).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def cap_thread_env() -> None:
    """One thread per pool for this process's future libraries and children, where the
    environment does not say otherwise (run.py's rule)."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")


def thread_report() -> str:
    """This process's native thread pools as one JSON line: torch's intra-op threads, each
    pool threadpoolctl finds (BLAS, OpenMP: ``"<library> (<file>)": threads``) and the
    thread variables of the environment."""
    import torch
    from threadpoolctl import threadpool_info

    pools = {f"{p['internal_api']} ({Path(p['filepath']).name})": p["num_threads"] for p in threadpool_info()}
    env = {var: os.environ.get(var) for var in THREAD_VARS}
    report = {"pid": os.getpid(), "torch": torch.get_num_threads(), "pools": pools, "env": env}
    return "threads: " + json.dumps(report)


def prepare_tracking_stores(cfgs: Iterable[DictConfig], launch_dir: Path) -> None:
    """Create each MLflow store and experiment the jobs will write to, once, here: jobs
    that open a new sqlite store at the same moment race on its schema migration (one of
    them fails). Only the ``tracking`` keys are read; a job whose config is bad fails in
    its own job."""
    from lwh.tracking.store import prepare_stores

    prepare_stores(
        (
            (OmegaConf.select(cfg, "tracking.tracking_uri", default=None),
             str(OmegaConf.select(cfg, "tracking.experiment", default="lwh")))
            for cfg in cfgs
            if OmegaConf.select(cfg, "tracking.backend", default=None) == "mlflow"
        ),
        launch_dir,
    )  # fmt: skip
