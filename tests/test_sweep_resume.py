"""Resumable, idempotent sweeps: a re-run skips finished runs, resumes interrupted ones into
the same MLflow run (kill -9 included), with each local launcher; and `experiments status`
tells the truth at each moment."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from budget import budget
from mlflow.tracking import MlflowClient

from lwh.checkpoint import read_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TINY = budget(steps=2000, eval_every=2000, episodes=3)
SHORT = budget(log_every=640, trajectories=1, max_steps=40, num_envs=4)

#: Long end-to-end checks (sweeps through run.py -m, kill -9, every launcher);
#: in process: test_sweep_reuse_in_process.
pytestmark = pytest.mark.e2e


def env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}


def sweep(tmp_path: Path, *args: str, name: str = "s") -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", *args, f"hydra.sweep.dir={tmp_path / name}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900, env=env(),
    )  # fmt: skip
    return out


def status(tmp_path: Path, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "experiments", "status", *args],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120, env=env(),
    )  # fmt: skip
    assert out.returncode == 0, out.stdout
    return out.stdout


def runs(tmp_path: Path, experiment: str) -> list:
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    return client.search_runs([client.get_experiment_by_name(experiment).experiment_id])


def cell_rows(report: str) -> dict[str, str]:
    """'prior=senavo sigma_h=0.2 seed=0' -> its state, from a status report."""
    rows = {}
    for line in report.splitlines():
        parts = line.split()
        if len(parts) >= 2 and "=" in parts[0] and not line.startswith("settings"):
            cell = " ".join(p for p in parts if "=" in p and not p.startswith(("train.", "eval.")))
            state = next(p for p in parts if "=" not in p)
            rows[cell] = state
    return rows


def test_fig7_sweep_again_adds_nothing_and_status_tells(tmp_path):
    # The command: 2 priors x 4 sigma_h, seed 0, beta = 0.
    out = sweep(tmp_path, "+experiment=fig7", "seed=0", *TINY, "hydra.launcher.processes=1")
    assert out.returncode == 0, out.stdout[-3000:]
    found = runs(tmp_path, "fig7")
    assert len(found) == 8 and {r.info.status for r in found} == {"FINISHED"}
    assert {r.data.params["beta"] for r in found} == {"0.0"}
    assert len({r.data.tags["lwh.run_key"] for r in found}) == 8
    assert {r.data.tags["lwh.sweep"] for r in found} == {"fig7"}
    report = status(tmp_path, "fig7")
    rows = cell_rows(report)
    assert len(rows) == 8 and set(rows.values()) == {"done"}, report
    assert "settings: eval.episodes=3 eval.every=2000 train.total_steps=2000" in report
    assert "8 cells: 8 done, 0 missing; nothing left" in report
    # The same grid at the preset's own settings: all 24 cells missing, with an ETA-less line.
    preset = status(tmp_path, "fig7", "seed=0,1,2")
    assert "24 cells: 0 done, 24 missing" in preset

    again = sweep(tmp_path, "+experiment=fig7", "seed=0", *TINY, "hydra.launcher.processes=1", name="s2")
    assert again.returncode == 0, again.stdout[-3000:]
    assert "8 of 8 jobs finished before" in again.stdout
    assert "Nothing to launch: every job finished before" in again.stdout and "Launching" not in again.stdout
    assert again.stdout.count(" SKIPPED ") == 8
    assert len(runs(tmp_path, "fig7")) == 8


def kill_after_checkpoints(tmp_path: Path, args: list[str], runs: list[str], timeout: float = 300) -> None:
    """Start the sweep ``args`` into ``tmp_path/a`` and SIGKILL it (the whole process group)
    once each of ``runs`` (job directories) has written a checkpoint."""
    log = tmp_path / "first.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run.py"), "-m", *args, f"hydra.sweep.dir={tmp_path / 'a'}"],
            cwd=tmp_path, env=env(), stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    dirs = [tmp_path / "a" / r for r in runs]
    try:
        deadline = time.monotonic() + timeout
        while not all((d / "checkpoints" / "last.pt").is_file() for d in dirs):
            assert proc.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, f"no checkpoints in {dirs}: " + log.read_text()[-3000:]
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_a_sweep_killed_with_sigkill_resumes_into_the_same_runs(tmp_path):
    args = ["+experiment=fig7", "seed=0", "prior=senavo", "sigma_h=0.2,0.3",
            *budget(steps=16000, checkpoint_every=4000, eval_every=8000, episodes=3), *SHORT,
            "hydra.launcher.processes=1"]  # fmt: skip
    kill_after_checkpoints(tmp_path, args, ["0-lwh-senavo-s0", "1-lwh-senavo-s0"])
    killed = runs(tmp_path, "fig7")
    assert len(killed) == 2 and {r.info.status for r in killed} == {"RUNNING"}
    report = status(tmp_path, "fig7")
    assert set(cell_rows(report).values()) == {"stalled"}, report

    out = sweep(tmp_path, *args, name="b")
    assert out.returncode == 0, out.stdout[-3000:]
    assert out.stdout.count("resuming the interrupted run in") == 2
    assert "Launching 2 jobs as 1 population(s)" in out.stdout  # the population re-forms
    assert "resumed 2 run(s) from step" in out.stdout
    found = runs(tmp_path, "fig7")
    assert len(found) == 2, "a resumed sweep creates no new run"
    assert {r.info.run_id for r in found} == {r.info.run_id for r in killed}
    for r in found:
        assert r.info.status == "FINISHED"
        assert r.data.tags["resumed"] == "1"
        assert r.data.tags["host.resumed_on"] == r.data.tags["host.machine"]  # resumed here
        # ... and its checkpoint keeps that for the next resume, which adds its own machine.
        state = read_checkpoint(Path(r.data.tags["run_dir"]) / "checkpoints" / "last.pt")
        assert state["resumed_on"] == [r.data.tags["host.machine"]]
        assert Path(r.data.tags["run_dir"]).parent == tmp_path / "a"  # it kept its directory
        history = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_metric_history(
            r.info.run_id, "train/fps"
        )
        steps = [m.step for m in history]
        assert len(steps) == len(set(steps)), "no step is logged twice"
    assert set(cell_rows(status(tmp_path, "fig7")).values()) == {"done"}


@pytest.mark.parametrize("launcher", ["basic", "joblib", "submitit_local"])
def test_each_local_launcher_skips_finished_runs(tmp_path, launcher):
    args = ["seed=0", *budget(steps=1280, eval_every=1280, episodes=2), *SHORT, f"hydra/launcher={launcher}"]
    first = sweep(tmp_path, *args)
    assert first.returncode == 0, first.stdout[-3000:]
    before = runs(tmp_path, "lwh")
    assert len(before) == 1 and {r.info.status for r in before} == {"FINISHED"}
    again = sweep(tmp_path, *args, name="s2")
    assert again.returncode == 0, again.stdout[-3000:]
    after = runs(tmp_path, "lwh")
    assert {r.info.run_id for r in after} == {r.info.run_id for r in before}
    if launcher == "basic":  # its log is the console
        assert again.stdout.count("finished before") == 1


def test_an_interrupted_run_resumes_under_another_launcher_and_failed_ones_rerun(tmp_path):
    args = ["seed=0", *budget(steps=12000, checkpoint_every=4000, eval_every=8000, episodes=3), *SHORT]
    kill_after_checkpoints(tmp_path, args, ["0-lwh-senavo-s0"])
    out = sweep(tmp_path, *args, "hydra/launcher=basic", name="b")
    assert out.returncode == 0, out.stdout[-3000:]
    assert "resuming the interrupted run in" in out.stdout
    (run,) = runs(tmp_path, "lwh")
    assert run.info.status == "FINISHED" and run.data.tags["resumed"] == "1"

    # Killed after its final checkpoint but before its MLflow run was closed: the re-run
    # repeats the final evaluation and closes it (no new run, no step written twice).
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    client.update_run(run.info.run_id, status="RUNNING")
    out = sweep(tmp_path, *args, "hydra/launcher=basic", name="b2")
    assert out.returncode == 0, out.stdout[-3000:]
    (run,) = runs(tmp_path, "lwh")
    assert run.info.status == "FINISHED" and run.data.tags["resumed"] == "2"
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "eval/success_rate")]
    assert len(steps) == len(set(steps))

    # A FAILED run is trained anew (a new run; the failed one stays, for its record).
    client.set_terminated(run.info.run_id, "FAILED")
    out = sweep(tmp_path, *args, "hydra/launcher=basic", name="c")
    assert out.returncode == 0, out.stdout[-3000:]
    assert "failed before: training it anew" in out.stdout
    found = runs(tmp_path, "lwh")
    assert sorted(r.info.status for r in found) == ["FAILED", "FINISHED"]
