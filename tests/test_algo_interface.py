"""The algorithm seam: a second algorithm registered from outside runs through run.py, and
the async runner exits promptly."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from budget import budget, tiny
from mlflow.tracking import MlflowClient
from running import start_training

from lwh.algos import ALGOS, RunContext, Runner

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = Path(__file__).resolve().parent / "plugins"
#: run.py, after importing the toy algorithm (as a user's own package would be).
LAUNCH = (
    "import runpy, sys; sys.path.insert(0, {plugins!r}); import toy_algo; "
    "sys.argv = ['run.py'] + sys.argv[1:]; runpy.run_path({run!r}, run_name='__main__')"
)


def run_toy(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    code = LAUNCH.format(plugins=str(PLUGINS), run=str(ROOT / "run.py"))
    search = f"hydra.searchpath=[file://{PLUGINS / 'conf'}]"
    return subprocess.run(
        [sys.executable, "-c", code, "algo=toy", search, *args],
        cwd=cwd, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip


def test_lwh_and_a3c_are_registered_runners():
    from lwh.envs import make_params
    from lwh.priors import NaiveLegs

    assert {"lwh", "a3c"} <= set(ALGOS)
    for name, prior in (("lwh", "naive"), ("a3c", "none")):
        spec = ALGOS[name]
        ctx = RunContext(make_params("paper"), "sparse", prior, 0.4, False, NaiveLegs(), 5e-5, 2, 0)
        spec.check(spec.defaults, ctx)
        runner = spec.make(spec.defaults, [ctx, dataclasses.replace(ctx, seed=1, sigma_h=0.3)])
        assert isinstance(runner, Runner) and runner.members == 2
        metrics = runner.iterate()
        assert runner.global_steps == 2 * 20 and len(metrics) == 2
        assert set(metrics[1]) == {"loss/policy", "loss/value", "loss/entropy"}
        assert runner.eval_policy(1)(np.zeros((3, 22), np.float32), np.ones(3, bool)).shape == (3, 2)
        runner.close()
        with pytest.raises(ValueError, match="differ only in seed, sigma_h, beta; they differ in num_envs"):
            spec.make(spec.defaults, [ctx, dataclasses.replace(ctx, num_envs=4)])


@pytest.mark.e2e  # in process: test_algo_plugin_in_process
def test_a_registered_toy_algorithm_runs_through_run_py(tmp_path):
    out = run_toy(
        [*tiny(steps=3200, eval_every=1600, episodes=4, max_steps=None), "algo.throttle=0.8"],
        tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.params["algo"] == "toy" and run.data.params["algo.throttle"] == "0.8"
    assert run.data.params["algo.steps_per_iter"] == "10"  # the schema's default
    assert "loss/toy" in run.data.metrics and "eval/success_rate" in run.data.metrics
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "eval/success_rate")]
    assert steps == [0, 1600, 3200]


@pytest.mark.e2e  # in process: test_algo_plugin_in_process
@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("algo.throttle=fast", "throttle"),  # the schema's type
        ("+algo.lr=0.1", "lr"),  # a key the schema lacks
        ("algo.throttle=2", "algo.throttle=2.0 must lie in [-1, 1]"),  # the algorithm's check
    ],
)
def test_the_toy_schema_validates(tmp_path, arg, needle):
    out = run_toy([arg, "tracking=none"], tmp_path)
    assert out.returncode != 0 and needle in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr


@pytest.mark.e2e  # in process: test_train's test_async_runner_trains_and_checkpoints
def test_async_run_exits_within_10_s_of_its_final_evaluation(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "algo.runner=async",
         *budget(num_envs=4, steps=4000, eval_every=100000, episodes=4, trajectories=0), "tracking=none"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    final_at = None
    lines = []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        if "final {" in line:
            final_at = time.monotonic()
    proc.wait(timeout=120)
    assert proc.returncode == 0, "".join(lines)[-3000:]
    assert final_at is not None
    assert time.monotonic() - final_at < 10.0


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.e2e  # in process: test_train's test_async_runner_trains_and_checkpoints
def test_async_workers_exit_when_the_main_process_is_killed(tmp_path):
    # Wait until both workers train: two progress lines (10 s apart) after the first steps.
    proc, _ = start_training(
        ["algo.runner=async", *budget(num_envs=2, steps=10**8, eval_every=10**8, episodes=2),
         "tracking=none"],
        tmp_path,
    )  # fmt: skip
    workers = [k for k in _children(proc.pid) if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text()]
    assert len(workers) == 2, workers
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()]
    for w in alive:
        os.kill(w, 9)
    assert not alive, "async workers outlived their killed parent"
