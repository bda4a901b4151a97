"""``run.py`` as a user runs it: bad input, a sweep, and resuming after ``kill -9``."""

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

ROOT = Path(__file__).resolve().parents[1]
SMALL = budget(log_every=1600, eval_every=8000, episodes=4, trajectories=1, max_steps=100)


def run_py(args: list[str], cwd: Path, timeout: float = 240, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.run(
        [sys.executable, str(ROOT / "run.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        **kw,
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["sigma_h=-0.1"], "sigma_h=-0.1 must be > 0"),
        # One run.py start each (seconds): the rest run in `make test-all`; test_train checks
        # every such value in process.
        pytest.param(["algo=foo"], "algo", marks=pytest.mark.e2e),
        pytest.param(["beta=-1"], "beta=-1.0 must be >= 0", marks=pytest.mark.e2e),
        pytest.param(["train.total_steps=many"], "total_steps", marks=pytest.mark.e2e),
        pytest.param(["no_such_key=1"], "no_such_key", marks=pytest.mark.e2e),
        pytest.param(["prior=expert"], "prior", marks=pytest.mark.e2e),
    ],
)
def test_bad_input_fails_fast_without_a_run(tmp_path, args, needle):
    t0 = time.monotonic()
    out = run_py(args, tmp_path, timeout=60)
    assert out.returncode != 0
    assert needle in out.stderr
    assert "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "mlflow.db").exists()  # no MLflow run was created


@pytest.mark.e2e  # run.py as a subprocess; fast: the bad-input case above starts one
def test_unknown_group_option_lists_the_valid_ones(tmp_path):
    out = run_py(["algo=foo"], tmp_path, timeout=60)
    assert "a3c" in out.stderr and "lwh" in out.stderr


@pytest.mark.e2e  # in process: test_population
def test_sweep_gives_one_finished_run_per_value(tmp_path):
    out = run_py(["-m", "sigma_h=0.2,0.3", *budget(steps=3200), *SMALL], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert sorted(r.data.params["sigma_h"] for r in runs) == ["0.2", "0.3"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert all("eval/success_rate" in r.data.metrics for r in runs)


def _histories(client: MlflowClient, run_id: str) -> dict[str, list[tuple[int, float]]]:
    run = client.get_run(run_id)
    return {
        k: [(m.step, m.value) for m in sorted(client.get_metric_history(run_id, k), key=lambda m: m.step)]
        for k in run.data.metrics
    }


@pytest.mark.e2e  # in process: test_sweep_reuse_in_process, test_train's resume tests
def test_kill_9_then_resume_continues_the_same_run(tmp_path):
    args = [*budget(steps=48000, checkpoint_every=8000), *SMALL]
    # Reference: the same run, uninterrupted.
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    assert run_py([*args, "hydra.run.dir=run"], ref_dir).returncode == 0
    # Interrupted: kill -9 once the first checkpoint exists, then resume.
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), *args, "hydra.run.dir=run"],
        cwd=work,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = work / "run" / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 180
    while not ckpt.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    client = MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    (killed,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert killed.info.status == "RUNNING"  # kill -9 leaves no chance to close it
    out = run_py([*args, "hydra.run.dir=run2", f"train.resume_from={work / 'run'}"], work)
    assert out.returncode == 0, out.stderr[-3000:]

    (resumed,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert resumed.info.run_id == killed.info.run_id and resumed.info.status == "FINISHED"
    assert resumed.data.tags["resumed"] == "1"
    ref_client = MlflowClient(f"sqlite:///{ref_dir / 'mlflow.db'}")
    (ref,) = ref_client.search_runs([ref_client.get_experiment_by_name("lwh").experiment_id])
    got, want = _histories(client, resumed.info.run_id), _histories(ref_client, ref.info.run_id)
    assert set(got) == set(want)
    for key in want:
        steps = [s for s, _ in got[key]]
        assert steps == sorted(set(steps)), f"{key}: duplicated steps"
        assert steps == [s for s, _ in want[key]], f"{key}: missing or extra steps"
        if key != "train/fps":  # timing differs; everything else replays exactly
            assert [v for _, v in got[key]] == pytest.approx([v for _, v in want[key]], rel=1e-6), key
