"""``hydra/launcher=population_slurm`` against a real single-node SLURM cluster
(``tests/cluster/slurm_up.sh``: munged, slurmctld and slurmd on this machine, accounting
off). Skipped, with the script's reason, where no cluster can be started (not root, no
packages). The module-scoped fixture keeps them on one xdist worker (conftest.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from budget import TINY, tiny
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tests" / "cluster" / "slurm_up.sh"
SLURM_DIR = Path(os.environ.get("LWH_SLURM_DIR", "/tmp/lwh-slurm"))

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def slurm() -> Iterator[dict[str, str]]:
    """The cluster up (started here if it is not, and then stopped afterwards), and the
    environment its clients need."""
    env = {**os.environ, "LWH_SLURM_DIR": str(SLURM_DIR), "SLURM_CONF": str(SLURM_DIR / "slurm.conf")}
    try:
        ping = subprocess.run(["scontrol", "ping"], env=env, capture_output=True, text=True, timeout=30)
        was_up = ping.returncode == 0 and "UP" in ping.stdout
    except (OSError, subprocess.TimeoutExpired):
        was_up = False
    up = subprocess.run(["bash", str(SCRIPT), "up"], capture_output=True, text=True, env=env, timeout=900)
    if up.returncode == 3:
        pytest.skip(f"no SLURM cluster here: {up.stderr.strip()}")
    assert up.returncode == 0, up.stdout + up.stderr
    env.pop("MLFLOW_TRACKING_URI", None)
    yield env
    subprocess.run(["scancel", "--user", "root"], env=env, capture_output=True, timeout=60)
    if not was_up:
        subprocess.run(["bash", str(SCRIPT), "down"], env=env, capture_output=True, timeout=120)


def _sweep(tmp_path: Path, env: dict[str, str], *args: str, timeout: float = 600) -> subprocess.Popen:
    log = open(tmp_path / "log.txt", "w")  # noqa: SIM115 - the process writes it until it ends
    return subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "-m", "hydra/launcher=population_slurm",
         "hydra.launcher.submitit.partition=debug", *args, f"hydra.sweep.dir={tmp_path / 'sweep'}"],
        cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip


def _finish(proc: subprocess.Popen, tmp_path: Path, timeout: float = 600) -> str:
    proc.wait(timeout=timeout)
    return (tmp_path / "log.txt").read_text()


def _runs(tmp_path: Path, experiment: str) -> list:
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    return client.search_runs([client.get_experiment_by_name(experiment).experiment_id])


def _squeue(env: dict[str, str], *args: str) -> str:
    return subprocess.run(["squeue", "-h", *args], env=env, capture_output=True, text=True, timeout=60).stdout


def test_a_fig7_sweep_lands_every_run_finished_in_one_job_per_population(slurm, tmp_path):
    proc = _sweep(tmp_path, slurm, "+experiment=fig7", "seed=0", *TINY)
    out = _finish(proc, tmp_path)
    assert proc.returncode == 0, out[-3000:]
    # 2 priors x 4 sigma_h: two populations of 4, one job array of 2 (cpus_per_task=1).
    assert (
        "Launching 8 jobs as 2 population(s) (sizes 4,4) in 2 submitit job(s) (slurm, 1 core(s) each)" in out
    )
    assert re.search(r"Submitted 2 submitit job\(s\) \(slurm\): (\d+)_0 \1_1", out), out[-3000:]
    assert re.search(r"multirun summary: 8 jobs, 2 population\(s\), \d+ s, 0 failed", out)
    assert len(re.findall(r"#\d FINISHED \+experiment=fig7", out)) == 8
    runs = _runs(tmp_path, "fig7")
    assert sorted(r.info.status for r in runs) == ["FINISHED"] * 8
    # Each run's run.log holds its own lines; the launcher log every line, jobs' included.
    for r in runs:
        own = (Path(r.data.tags["run_dir"]) / "run.log").read_text()
        assert re.findall(r"- (\S+): final ", own) == [r.info.run_name], own
    every = (tmp_path / "sweep" / "multirun.log").read_text()
    assert sorted(re.findall(r"- (\S+): final ", every)) == sorted(r.info.run_name for r in runs)
    assert len(set(re.findall(r"\]\[(\d+)\]\[lwh.train.hooks\]", every))) == 2  # from the two jobs
    # Accounting is off: job states come from squeue, without sacct's warning on every poll.
    assert "job states come from squeue, not sacct" in out
    assert "Bypassing sacct error" not in out and "accounting storage is disabled" not in out


def _wait(predicate, what: str, proc: subprocess.Popen, tmp_path: Path, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"{what}:\n{(tmp_path / 'log.txt').read_text()[-3000:]}")
        time.sleep(0.5)


def _restarts(env: dict[str, str], job: str) -> int:
    """How often SLURM has restarted ``job``; while it waits to start again, its begin time
    (two minutes after a requeue) is moved to now."""
    state = _squeue(env, "-j", job, "-o", "%T|%r").strip()
    if state.startswith("PENDING") and "BeginTime" in state:
        subprocess.run(["scontrol", "update", f"jobid={job}", "StartTime=now"], env=env, timeout=60)
    info = subprocess.run(
        ["scontrol", "show", "job", job], env=env, capture_output=True, text=True, timeout=60
    )
    running = state.startswith("RUNNING")
    found = re.search(r"Restarts=(\d+)", info.stdout)
    return int(found.group(1)) if found and running else 0


def test_a_requeued_job_resumes_into_the_same_runs_with_no_step_written_twice(slurm, tmp_path):
    budget = tiny(steps=60000, checkpoint_every=8000, eval_every=20000, log_every=4000)
    proc = _sweep(tmp_path, slurm, "seed=0,1", *budget)
    checkpoints = [
        tmp_path / "sweep" / d / "checkpoints" / "last.pt" for d in ("0-lwh-senavo-s0", "1-lwh-senavo-s1")
    ]
    _wait(lambda: all(c.is_file() for c in checkpoints), "no first checkpoints", proc, tmp_path)
    (job,) = _squeue(slurm, "-o", "%i", "--states=RUNNING").split()
    subprocess.run(["scontrol", "requeue", job], env=slurm, check=True, timeout=60)
    _wait(lambda: _restarts(slurm, job) >= 1, "the requeued job did not start again", proc, tmp_path)
    out = _finish(proc, tmp_path)
    assert proc.returncode == 0, out[-3000:]
    runs = _runs(tmp_path, "lwh")
    assert sorted(r.info.status for r in runs) == ["FINISHED", "FINISHED"], out[-3000:]
    assert {r.data.tags.get("resumed") for r in runs} == {"1"}, out[-3000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    for run in runs:
        assert run.data.tags["run_dir"] in {str(c.parent.parent) for c in checkpoints}
        for key in run.data.metrics:
            steps = Counter(m.step for m in client.get_metric_history(run.info.run_id, key))
            assert max(steps.values()) == 1, (key, [s for s, n in steps.items() if n > 1])


def test_a_cancelled_job_ends_its_runs_killed_and_the_sweep_run_again_completes_them(slurm, tmp_path):
    budget = tiny(steps=40000, checkpoint_every=8000, eval_every=20000, log_every=4000)
    args = ("seed=0,1", *budget)
    proc = _sweep(tmp_path, slurm, *args)
    checkpoints = [
        tmp_path / "sweep" / d / "checkpoints" / "last.pt" for d in ("0-lwh-senavo-s0", "1-lwh-senavo-s1")
    ]
    _wait(lambda: all(c.is_file() for c in checkpoints), "no first checkpoints", proc, tmp_path)
    (job,) = _squeue(slurm, "-o", "%i", "--states=RUNNING").split()
    subprocess.run(["scancel", job], env=slurm, check=True, timeout=60)
    out = _finish(proc, tmp_path)
    assert proc.returncode != 0, out[-3000:]  # the multirun fails: its jobs had no result
    assert re.search(r"multirun summary: 2 jobs, 1 population\(s\), \d+ s, 2 failed", out), out[-3000:]
    assert sorted(r.info.status for r in _runs(tmp_path, "lwh")) == ["KILLED", "KILLED"], out[-3000:]
    again = _sweep(tmp_path, slurm, *args)
    out = _finish(again, tmp_path)
    assert again.returncode == 0, out[-3000:]
    runs = _runs(tmp_path, "lwh")
    assert sorted(r.info.status for r in runs) == ["FINISHED", "FINISHED"], out[-3000:]  # the same two runs
    assert {r.data.tags.get("resumed") for r in runs} == {"1"}


def test_a_job_over_its_memory_limit_ends_its_runs_failed_with_the_reason(slurm, tmp_path):
    # 2 members x 4000 envs with update=a3c: the first update's per-segment gradients
    # (4000 x 2 x 121,792 floats) pass the job's 0.8 GB after its runs are tracked; SLURM
    # kills the job (OverMemoryKill, SIGKILL).
    big = ("train.num_envs=4000", "algo.update=a3c", "hydra.launcher.submitit.mem_gb=0.8")
    proc = _sweep(tmp_path, slurm, "seed=0,1", *big, *TINY)
    out = _finish(proc, tmp_path)
    assert proc.returncode != 0, out[-3000:]
    assert re.search(r"multirun summary: 2 jobs, 1 population\(s\), \d+ s, 2 failed", out), out[-3000:]
    assert "Exceeded job memory limit" in out or "exceeded memory limit" in out, out[-3000:]
    runs = _runs(tmp_path, "lwh")
    assert sorted(r.info.status for r in runs) == ["FAILED", "FAILED"], out[-3000:]  # not RUNNING
    for run in runs:
        assert run.data.tags["failure"].startswith("its process died: submitit job"), run.data.tags["failure"]
        assert "memory limit" in run.data.tags["failure"]


def test_jobs_finish_after_the_launching_command_is_killed_and_a_rerun_skips_them(slurm, tmp_path):
    budget = tiny(steps=30000, checkpoint_every=10000, eval_every=30000, log_every=5000)
    args = ("+experiment=fig7", "seed=0", "prior=naive", "sigma_h=0.2,0.3", *budget)
    proc = _sweep(tmp_path, slurm, *args)
    _wait(lambda: bool(_squeue(slurm, "-o", "%i", "--states=RUNNING").split()), "no job ran", proc, tmp_path)
    proc.kill()  # kill -9: the launcher cannot cancel anything
    proc.wait(timeout=60)
    deadline = time.monotonic() + 300
    while _squeue(slurm, "-o", "%i").split() and time.monotonic() < deadline:
        time.sleep(1)
    assert not _squeue(slurm, "-o", "%i").split(), "the jobs did not finish"
    assert sorted(r.info.status for r in _runs(tmp_path, "fig7")) == ["FINISHED", "FINISHED"]
    status = subprocess.run(
        [sys.executable, "-m", "experiments", "status", "fig7", *args[1:],
         "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"],
        cwd=ROOT, env=slurm, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert status.returncode == 0, status.stdout + status.stderr
    assert "2 cells: 2 done" in status.stdout, status.stdout
    again = _sweep(tmp_path, slurm, *args)
    out = _finish(again, tmp_path)
    assert again.returncode == 0, out[-3000:]
    assert "2 of 2 jobs finished before" in out, out[-3000:]
    assert "Submitted" not in out  # nothing trained again
    assert len(_runs(tmp_path, "fig7")) == 2
