"""The population launcher: grouping, and multiruns through run.py."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient
from running import start_training

from hydra_plugins.lwh_population_launcher.population_launcher import (
    PopulationLauncher,
    plan_groups,
    run_in_processes,
)
from lwh.config import register_configs

ROOT = Path(__file__).resolve().parents[1]
TINY = ["train.total_steps=1280", "train.log_every=640", "eval.every=1280", "eval.episodes=2",
        "eval.trajectories=1", "+env.overrides.max_steps=40"]  # fmt: skip


def test_plan_groups_by_key_size_and_processes():
    keys = ["a", "a", "b", "a", None, "a", "b"]
    assert plan_groups(keys, max_members=16, processes=1) == [[0, 1, 3, 5], [2, 6], [4]]
    assert plan_groups(keys, max_members=3, processes=1) == [[0, 1, 3], [2, 6], [4], [5]]
    # Fewer groups than processes: the largest is halved until every process has one.
    assert plan_groups(["a"] * 4, max_members=16, processes=2) == [[0, 1], [2, 3]]
    assert plan_groups(["a"] * 5, max_members=16, processes=4) == [[0, 1], [2], [3], [4]]
    assert plan_groups(["a", "b"], max_members=16, processes=8) == [[0], [1]]
    with pytest.raises(ValueError, match=r"hydra.launcher.max_members=0 must be >= 1"):
        plan_groups(keys, max_members=0, processes=1)


def _one_run_group(run_dir: Path) -> list:
    """A group of one tiny run, as the launcher hands it to a worker."""
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=TINY)
    return [(cfg, str(run_dir), list(TINY), "run.log")]


def test_a_worker_gets_the_launchers_environment_and_directory_as_they_are_now(tmp_path, monkeypatch):
    """A fork server's workers fork from the server as it was when it started; each must
    still get the launcher's environment and working directory of the moment it starts."""
    for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
        monkeypatch.delenv(key)
    for name, method in (("first", "forkserver"), ("second", "forkserver"), ("spawned", "spawn")):
        launch = tmp_path / name
        launch.mkdir()
        monkeypatch.chdir(launch)
        if name != "first":  # relative: the worker must also be in the launch directory
            monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///named.db")
        ((group, outcome),) = run_in_processes(
            [_one_run_group(launch / "run")], str(launch), 1, [[0]], method
        )
        assert group == [0] and outcome[0][0] == "FINISHED", outcome
        store = "mlflow.db" if name == "first" else "named.db"
        assert sorted(p.name for p in launch.glob("*.db")) == [store], name
        client = MlflowClient(f"sqlite:///{launch / store}")
        (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
        assert run.info.status == "FINISHED" and run.data.tags["run_dir"] == str(launch / "run")


def test_a_start_method_the_platform_lacks_is_refused_by_name():
    with pytest.raises(
        ValueError, match=r"hydra.launcher.start_method='fork' must be one of forkserver, spawn"
    ):
        PopulationLauncher(start_method="fork")
    assert PopulationLauncher(start_method="spawn").start_method == "spawn"
    assert PopulationLauncher().start_method == "forkserver"  # Linux


def multirun(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", *args, *TINY],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600, env=env,
    )  # fmt: skip
    out.stderr = out.stdout  # one stream: Hydra's log and the runs' output, interleaved
    return out


def runs(tmp_path: Path) -> list:
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    return client.search_runs([client.get_experiment_by_name("lwh").experiment_id])


def test_the_cards_sweep_trains_as_one_population_and_lands_four_runs(tmp_path):
    out = multirun(
        tmp_path, "algo=lwh", "prior=naive", "sigma_h=0.2,0.3,0.4,0.5", "hydra.launcher.processes=1"
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Launching 4 jobs as 1 population(s) (sizes 4) on 1 process(es)" in out.stderr
    found = runs(tmp_path)
    assert sorted(r.data.params["sigma_h"] for r in found) == ["0.2", "0.3", "0.4", "0.5"]
    assert {r.info.status for r in found} == {"FINISHED"}
    assert {r.data.tags["population"] for r in found} == {"1/4", "2/4", "3/4", "4/4"}
    for r in found:
        run_dir = Path(r.data.tags["run_dir"])
        assert (run_dir / ".hydra" / "overrides.yaml").is_file() and (run_dir / "run.log").is_file()
        assert (run_dir / "result.json").is_file() and (run_dir / "trajectory_0.png").is_file()
    assert out.stderr.count(" FINISHED ") == 4 and "multirun summary: 4 jobs, 1 population(s)" in out.stderr


def test_mixed_algorithms_form_separate_groups_on_two_processes(tmp_path):
    out = multirun(tmp_path, "algo=lwh,a3c", "seed=0,1", "hydra.launcher.processes=2")
    assert out.returncode == 0, out.stderr[-3000:]
    assert re.search(r"Launching 4 jobs as 2 population\(s\) \(sizes 2,2\) on 2 process", out.stderr)
    found = runs(tmp_path)
    pops = sorted((r.data.params["algo"], r.data.tags["population"]) for r in found)
    assert pops == [("a3c", "1/2"), ("a3c", "2/2"), ("lwh", "1/2"), ("lwh", "2/2")]


def test_a_failing_job_fails_the_multirun_after_the_others_finished(tmp_path):
    out = multirun(tmp_path, "eval.seed=0,-1", "hydra.launcher.processes=1")
    assert out.returncode != 0
    assert "multirun summary: 2 jobs, 2 population(s)" in out.stderr and "1 failed" in out.stderr
    assert re.search(r"#1 FAILED .*eval.seed=-1 must be >= 0", out.stderr)
    assert [r.info.status for r in runs(tmp_path)] == ["FINISHED"]


def test_the_basic_launcher_still_runs_jobs_one_by_one(tmp_path):
    out = multirun(tmp_path, "hydra/launcher=basic", "seed=0,1")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Launching 2 jobs locally" in out.stderr
    assert {r.data.tags["population"] for r in runs(tmp_path)} == {"1/1"}


def test_ctrl_c_stops_every_group_and_ends_the_runs_killed(tmp_path):
    proc, log = start_training(
        ["-m", "seed=0,1,2", "hydra.launcher.processes=2", "train.total_steps=100000000", "eval.episodes=2",
         "eval.every=100000000"],
        tmp_path,
    )  # fmt: skip
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=90)
    assert proc.returncode != 0
    found = runs(tmp_path)
    # Both groups were training (seeds 0, 1 | 2); none of their runs is left RUNNING.
    assert len(found) == 3 and {r.info.status for r in found} == {"KILLED"}, log.read_text()[-3000:]
