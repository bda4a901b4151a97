"""Launchers beyond the default: Hydra's joblib and submitit (one run per job) and the
population launcher on submitit (one population per job), through run.py at a tiny budget,
with submitit's local executor standing in for SLURM."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from budget import TINY, tiny
from hydra import compose, initialize_config_dir
from hydra._internal.callbacks import Callbacks
from hydra.core.global_hydra import GlobalHydra
from hydra.types import HydraContext, RunMode
from mlflow.tracking import MlflowClient

from hydra_plugins.lwh_population_launcher.group_run import Group
from hydra_plugins.lwh_population_launcher.population_launcher import plan_jobs
from hydra_plugins.lwh_population_launcher.processes import ship
from hydra_plugins.lwh_population_launcher.submitit_backend import GroupsJob, SubmititConf, run_on_submitit
from hydra_plugins.lwh_population_launcher.sweep_jobs import sweep_job
from lwh.config import register_configs

register_configs()
ROOT = Path(__file__).resolve().parents[1]


def multirun(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """``run.py -m`` in ``tmp_path`` (its MLflow store: ``tmp_path/mlflow.db``, new)."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", *args, *TINY, f"hydra.sweep.dir={tmp_path / 'sweep'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300, env=env,
    )  # fmt: skip


def runs(tmp_path: Path) -> list:
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    return client.search_runs([client.get_experiment_by_name("lwh").experiment_id])


def thread_reports(run_dir: Path) -> list[dict]:
    """The ``threads: {...}`` lines a job logged from inside its process."""
    text = (run_dir / "run.log").read_text()
    return [json.loads(m) for m in re.findall(r"threads: (\{.*\})", text)]


def assert_one_thread_per_pool(report: dict) -> None:
    assert report["torch"] == 1, report
    assert report["pools"] and set(report["pools"].values()) == {1}, report  # BLAS and OpenMP
    assert report["env"] == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def check_good_and_bad(tmp_path: Path, out: subprocess.CompletedProcess) -> list:
    """A sweep of sigma_h=0.4,-1 (x seeds): the good runs FINISHED, with their directories and
    one thread per pool inside the job; each bad job failed alone; the multirun failed."""
    assert out.returncode != 0 and "ConfigError: sigma_h=-1.0 must be > 0.0" in out.stdout, out.stdout[-3000:]
    found = runs(tmp_path)
    assert found and {r.data.params["sigma_h"] for r in found} == {"0.4"}  # a bad config writes nothing
    assert {r.info.status for r in found} == {"FINISHED"}, out.stdout[-3000:]
    for r in found:
        run_dir = Path(r.data.tags["run_dir"])
        assert run_dir.parent == tmp_path / "sweep"
        assert (run_dir / ".hydra" / "overrides.yaml").is_file() and (run_dir / "result.json").is_file()
        (report,) = thread_reports(run_dir)
        assert_one_thread_per_pool(report)
    return found


@pytest.mark.parametrize(
    "launcher",
    [
        "population_slurm",
        "slurm",
        "lwh_joblib",
        "lwh_submitit_local",
        "joblib",
        "submitit_local",
        "submitit_slurm",
    ],
)
def test_every_launcher_composes_with_the_config(launcher):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    target = cfg.hydra.launcher._target_
    assert target.split(".")[-1] in {
        "PopulationLauncher",
        "LwhSubmititSlurmLauncher",
        "LwhJoblibLauncher",
        "LwhSubmititLocalLauncher",
        "JoblibLauncher",
        "LocalLauncher",
        "SlurmLauncher",
    }
    if launcher in ("slurm", "population_slurm"):
        node = cfg.hydra.launcher.submitit if launcher == "population_slurm" else cfg.hydra.launcher
        assert node.cpus_per_task == 1 and node.max_num_timeout == 3
        assert "export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1" in node.setup


def test_plan_jobs_fills_each_jobs_cores_and_never_halves_to_the_launching_machine():
    keys = ["a"] * 4 + ["b"] * 2 + [None]
    # One core per job: a population per job, as large as max_members allows.
    assert plan_jobs(keys, max_members=16, per_job=1) == [[[0, 1, 2, 3]], [[4, 5]], [[6]]]
    assert plan_jobs(keys, max_members=3, per_job=1) == [[[0, 1, 2]], [[3]], [[4, 5]], [[6]]]
    # Two cores per job: two populations each; the last job halves its own to fill its cores.
    assert plan_jobs(keys, max_members=16, per_job=2) == [[[0, 1, 2, 3], [4, 5]], [[6]]]
    assert plan_jobs(["a"] * 4, max_members=16, per_job=2) == [[[0, 1], [2, 3]]]
    with pytest.raises(ValueError, match=r"cpus_per_task=0 must be >= 1"):
        plan_jobs(keys, max_members=16, per_job=0)


def _one_job_group(sweep_dir: Path, name: str) -> bytes:
    """A group of one job that is not planned (its task is not lwh's training: it fails),
    in ``sweep_dir/name``, shipped as the launcher ships it."""

    def failing_task(cfg):  # a closure, shipped by value (the job cannot import this module)
        raise ValueError(f"no good: seed {cfg.seed}")

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        loader = GlobalHydra.instance().hydra.config_loader
        where = [f"hydra.sweep.dir={sweep_dir}", f"hydra.sweep.subdir={name}"]
        config = loader.load_configuration("config", where, RunMode.MULTIRUN)
        context = HydraContext(config_loader=loader, callbacks=Callbacks(config))
        return ship(Group(failing_task, context, [sweep_job(context, config, 0, ["seed=3"])]))


def test_a_submitit_job_without_a_result_fails_only_its_own_groups(tmp_path):
    # Job 0: a group whose task fails inside the job and returns that result (run_job's).
    # Job 1: its output directory cannot be made, so the job itself raises (as a killed job
    # has no result either); its group's job fails, and job 0 is still read back.
    (tmp_path / "a_file").write_text("")
    payloads = [[_one_job_group(tmp_path, "r0")], [_one_job_group(tmp_path / "a_file", "r1")]]
    conf = SubmititConf(cluster="local", folder=str(tmp_path / "submitit" / "%j"), timeout_min=5)
    ended = dict((tuple(g), o) for g, o in run_on_submitit(conf, [[[0]], [[1]]], payloads, str(tmp_path)))
    ((failed,), (lost,)) = ended[(0,)], ended[(1,)]
    assert failed.status == "FAILED" and str(failed.error) == "no good: seed 3"
    assert failed.ret is not None and failed.ret.overrides == ["seed=3"]
    assert (tmp_path / "r0" / ".hydra" / "overrides.yaml").is_file()
    assert lost.status == "FAILED" and lost.ret is None
    assert re.fullmatch(r"submitit job \d+ ended without a result: NotADirectoryError: .*a_file/r1'",
                        str(lost.error))  # fmt: skip


def test_a_requeued_job_is_the_same_job_planned_again():
    job = GroupsJob(start_method="spawn")
    delayed = job.checkpoint([[0, 1]], [b"payload"], "/launch")
    assert delayed.args == ([[0, 1]], [b"payload"], "/launch")
    assert (delayed.function.requeued, delayed.function.start_method, job.requeued) == (True, "spawn", False)


@pytest.mark.e2e  # run.py -m on submitit/joblib; fast: plan_jobs, run_on_submitit
def test_joblib_runs_each_job_in_a_process_and_a_bad_config_fails_alone(tmp_path):
    out = multirun(tmp_path, "hydra/launcher=lwh_joblib", "seed=0", "sigma_h=0.4,-1")
    assert "Joblib.Parallel(n_jobs=-1" in out.stdout
    check_good_and_bad(tmp_path, out)


@pytest.mark.e2e  # run.py -m on submitit/joblib; fast: plan_jobs, run_on_submitit
def test_submitit_local_runs_each_job_as_a_submitit_job(tmp_path):
    out = multirun(tmp_path, "hydra/launcher=lwh_submitit_local", "seed=0", "sigma_h=0.4,-1")
    check_good_and_bad(tmp_path, out)
    assert len([p for p in (tmp_path / "sweep" / ".submitit").iterdir() if p.name.isdigit()]) == 2


@pytest.mark.e2e  # run.py -m on submitit/joblib; fast: plan_jobs, run_on_submitit
def test_populations_on_submitit_one_job_each_and_a_preempted_job_resumes(tmp_path):
    # The good group trains long enough to be pre-empted once it has a checkpoint: submitit's
    # signal, as SLURM sends it, requeues the job, and both runs resume into their MLflow runs.
    budget = tiny(steps=40000, checkpoint_every=8000, eval_every=40000, log_every=None)
    log = tmp_path / "log.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run.py"), "-m", "hydra/launcher=population_slurm",
             "hydra.launcher.submitit.cluster=local", "seed=0,1", "sigma_h=0.4,-1", *budget,
             f"hydra.sweep.dir={tmp_path / 'sweep'}"],
            cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT, text=True,
            env={k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"},
        )  # fmt: skip
    # Both members' first checkpoints (members write theirs one after the other; a member
    # without one would train anew, in a population of its own).
    checkpoints = [
        tmp_path / "sweep" / d / "checkpoints" / "last.pt" for d in ("0-lwh-senavo-s0", "2-lwh-senavo-s1")
    ]
    deadline = time.monotonic() + 180
    while not all(c.is_file() for c in checkpoints) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(c.is_file() for c in checkpoints), log.read_text()[-3000:]
    for pid in submitit_tasks(tmp_path):  # the good group's job (the bad ones have ended)
        os.kill(pid, signal.SIGUSR2)
    proc.wait(timeout=240)
    out = subprocess.CompletedProcess(proc.args, proc.returncode, log.read_text())
    # The bad jobs are settled by the launcher's plan (answered through run_job there); the
    # good ones train as one population in one submitit job.
    expected = "Launching 2 jobs as 1 population(s) (sizes 2) in 1 submitit job(s) (local, 1 core(s) each)"
    assert expected in out.stdout, out.stdout[-3000:]
    found = check_good_and_bad(tmp_path, out)
    assert sorted(r.data.tags["population"] for r in found) == ["1/2", "2/2"]
    assert {r.data.tags.get("resumed") for r in found} == {"1"}, out.stdout[-3000:]
    # Both members trained in the one process of their (requeued) submitit job.
    assert len({thread_reports(Path(r.data.tags["run_dir"]))[0]["pid"] for r in found}) == 1
    assert re.search(r"multirun summary: 4 jobs, 1 population\(s\), \d+ s, 2 failed", out.stdout)
    assert len(re.findall(r"#\d FAILED .* sigma_h=-1\b.*: sigma_h=-1\.0 must be > 0\.0", out.stdout)) == 2


def submitit_tasks(tmp_path: Path) -> list[int]:
    """Processes running a submitit job of this test (``python -m submitit.core._submit``)."""
    pids = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = cmdline.read_bytes().split(b"\0")
        except OSError:  # ended meanwhile
            continue
        if b"submitit.core._submit" in args and any(str(tmp_path).encode() in a for a in args):
            pids.append(int(cmdline.parent.name))
    return pids
