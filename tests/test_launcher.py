"""The population launcher: grouping, and multiruns through run.py."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from multiprocessing import forkserver
from pathlib import Path

import pytest
from budget import TINY, budget
from hydra import initialize_config_dir
from hydra._internal.callbacks import Callbacks
from hydra.core.global_hydra import GlobalHydra
from hydra.types import HydraContext, RunMode
from mlflow.tracking import MlflowClient
from running import start_training

from hydra_plugins.lwh_population_launcher.group_run import Group
from hydra_plugins.lwh_population_launcher.population_launcher import (
    PopulationLauncher,
    default_start_method,
    plan_groups,
    run_in_processes,
)
from hydra_plugins.lwh_population_launcher.processes import ship
from hydra_plugins.lwh_population_launcher.sweep_jobs import plan_sweep, sweep_job
from lwh.config import register_configs
from lwh.runlock import LOCK_NAME, is_locked
from lwh.tracking.store import prepare_store
from lwh.tracking.uri import resolve_tracking_uri

ROOT = Path(__file__).resolve().parents[1]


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


def run_task():
    """run.py's task function (what Hydra's run_job calls), unwrapped from hydra.main."""
    spec = importlib.util.spec_from_file_location("lwh_run_py", ROOT / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main.__wrapped__


def _one_run_group(run_dir: Path, seed: int = 0, *extra: str) -> bytes:
    """A group of one tiny run in ``run_dir``, planned here and shipped as the launcher ships
    it to a worker."""
    register_configs()
    overrides = [f"seed={seed}", *TINY, *extra]
    where = [f"hydra.sweep.dir={run_dir.parent}", f"hydra.sweep.subdir={run_dir.name}"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        loader = GlobalHydra.instance().hydra.config_loader
        config = loader.load_configuration("config", where, RunMode.MULTIRUN)
        context = HydraContext(config_loader=loader, callbacks=Callbacks(config))
        job = sweep_job(context, config, 0, overrides)
        planned = plan_sweep([job], Path.cwd())
        (member,) = planned.members.values()
        return ship(Group(run_task(), context, [job], [member], member.resume_point))


def test_a_group_trains_in_a_worker_process_through_run_job(tmp_path, monkeypatch):
    """One shipped group in one fork-server worker: it trains there, through Hydra's run_job
    (its .hydra/ files), and its result comes back (the fast check of run_in_processes; the
    killed worker and fork server are e2e)."""
    for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    payload = _one_run_group(tmp_path / "run")
    ((group, results),) = run_in_processes([payload], str(tmp_path), 1, [[0]], "forkserver")
    assert group == [0] and results[0].status == "FINISHED", results
    assert results[0].rate is not None and 0.0 <= results[0].rate <= 1.0
    assert (tmp_path / "run" / ".hydra" / "overrides.yaml").is_file()
    assert json.loads((tmp_path / "run" / "result.json").read_text())["steps"] == 1280  # TINY


@pytest.mark.e2e  # three runs in fork-server and spawned workers; fast: the one-group test above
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
            # (a store name of its own: MLflow keeps a store open per URI in this process,
            # where the run is planned)
            monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{name}.db")
        payload = _one_run_group(launch / "run")
        ((group, results),) = run_in_processes([payload], str(launch), 1, [[0]], method)
        assert group == [0] and results[0].status == "FINISHED", results
        assert (launch / "run" / ".hydra" / "overrides.yaml").is_file()  # run_job's, in the worker
        store = "mlflow.db" if name == "first" else f"{name}.db"
        assert sorted(p.name for p in launch.glob("*.db")) == [store], name
        client = MlflowClient(f"sqlite:///{launch / store}")
        (run,) = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
        assert run.info.status == "FINISHED" and run.data.tags["run_dir"] == str(launch / "run")


def test_an_unknown_start_method_is_refused_by_name():
    match = r"hydra.launcher.start_method='fork' must be one of forkserver, spawn"
    with pytest.raises(ValueError, match=match):
        PopulationLauncher(start_method="fork")
    assert PopulationLauncher(start_method="spawn").start_method == "spawn"
    assert PopulationLauncher().start_method == default_start_method()
    assert default_start_method() == ("forkserver" if sys.platform != "win32" else "spawn")


def _pid_in_lock(run_dir: Path, timeout: float = 120) -> int:
    """The pid of the process that trains ``run_dir`` (its run lock holds it)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(FileNotFoundError, ValueError):
            return int((run_dir / LOCK_NAME).read_text())
        time.sleep(0.1)
    raise TimeoutError(f"no run lock in {run_dir}")


@pytest.mark.e2e  # worker processes and a fork server killed with -9
def test_a_dead_worker_fails_its_own_group_and_a_dead_fork_server_fails_none(tmp_path, monkeypatch):
    """A worker killed with -9 fails its own group only. The fork server killed while two
    workers train fails neither group: its sentinels fire at once, but the workers go on,
    and each group's outcome is what its worker reports."""
    for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    prepare_store(resolve_tracking_uri(None, tmp_path), "lwh", tmp_path / "mlruns")  # as the launcher does
    long = _one_run_group(tmp_path / "long", 0, "train.total_steps=10000000")
    short = _one_run_group(tmp_path / "short", 1)
    ended = run_in_processes([long, short], str(tmp_path), 2, [[0], [1]], "forkserver")
    first = next(ended)  # the short group; the long one trains on
    os.kill(_pid_in_lock(tmp_path / "long"), signal.SIGKILL)
    outcomes = {tuple(g): o for g, o in [first, *ended]}
    assert outcomes[(1,)][0].status == "FINISHED", outcomes
    (result,) = outcomes[(0,)]
    assert result.status == "FAILED" and result.rate is None and result.ret is None, outcomes
    assert "exited with code -9" in str(result.error)

    budget = ("train.total_steps=20000", "eval.every=20000")
    groups = [_one_run_group(tmp_path / name, seed, *budget) for seed, name in enumerate(("a", "b"))]
    found: list = []
    consumer = threading.Thread(
        target=lambda: found.extend(run_in_processes(groups, str(tmp_path), 2, [[0], [1]], "forkserver"))
    )
    consumer.start()
    pids = [_pid_in_lock(tmp_path / name) for name in ("a", "b")]
    os.kill(forkserver._forkserver._forkserver_pid, signal.SIGKILL)  # the server, not a worker
    assert all(is_locked(tmp_path / name) for name in ("a", "b"))  # both still train
    consumer.join(timeout=300)
    assert sorted((g, o[0].status) for g, o in found) == [([0], "FINISHED"), ([1], "FINISHED")], found
    deadline = time.monotonic() + 60  # they sent their outcomes; now they exit
    while [pid for pid in pids if _alive(pid)] and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in pids if _alive(pid)]  # ended (zombies: their parent is gone)


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (Linux)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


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


@pytest.mark.e2e  # run.py -m; in process: the plan_groups and run_in_processes tests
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
        # Its own lines only: its final evaluation, and the thread pools of its process.
        own = (run_dir / "run.log").read_text()
        assert re.findall(r"- (\S+): final ", own) == [r.info.run_name], own
        assert own.count("threads: {") == 1, own
    assert out.stderr.count(" FINISHED ") == 4 and "multirun summary: 4 jobs, 1 population(s)" in out.stderr
    # The launcher's log has every line, the launcher's own and the population's.
    (sweep_dir,) = {Path(r.data.tags["run_dir"]).parent for r in found}
    every = (sweep_dir / "multirun.log").read_text()
    assert sorted(re.findall(r"- (\S+): final ", every)) == sorted(r.info.run_name for r in found)
    assert "Launching 4 jobs as 1 population(s)" in every and "multirun summary: 4 jobs" in every


@pytest.mark.e2e  # run.py -m; in process: the plan_groups and run_in_processes tests
def test_mixed_algorithms_form_separate_groups_on_two_processes(tmp_path):
    out = multirun(tmp_path, "algo=lwh,a3c", "seed=0,1", "hydra.launcher.processes=2")
    assert out.returncode == 0, out.stderr[-3000:]
    assert re.search(r"Launching 4 jobs as 2 population\(s\) \(sizes 2,2\) on 2 process", out.stderr)
    found = runs(tmp_path)
    pops = sorted((r.data.params["algo"], r.data.tags["population"]) for r in found)
    assert pops == [("a3c", "1/2"), ("a3c", "2/2"), ("lwh", "1/2"), ("lwh", "2/2")]


@pytest.mark.e2e  # run.py -m; in process: the plan_groups and run_in_processes tests
def test_a_failing_job_fails_the_multirun_after_the_others_finished(tmp_path):
    out = multirun(tmp_path, "eval.seed=0,-1", "hydra.launcher.processes=1")
    assert out.returncode != 0
    # The bad job is settled by the plan (it never trains) and still runs through Hydra's
    # run_job: its task reports the error, and it has its .hydra/ files.
    assert "multirun summary: 2 jobs, 1 population(s)" in out.stderr and "1 failed" in out.stderr
    assert re.search(r"#1 FAILED .*eval.seed=-1 must be >= 0", out.stderr)
    assert "error: eval.seed=-1 must be >= 0" in out.stderr  # run.py's own report
    (bad,) = tmp_path.glob("multirun/*/*/1-*")
    assert "- eval.seed=-1\n" in (bad / ".hydra" / "overrides.yaml").read_text()
    assert [r.info.status for r in runs(tmp_path)] == ["FINISHED"]


@pytest.mark.e2e  # run.py -m; in process: the plan_groups and run_in_processes tests
def test_the_basic_launcher_still_runs_jobs_one_by_one(tmp_path):
    out = multirun(tmp_path, "hydra/launcher=basic", "seed=0,1")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Launching 2 jobs locally" in out.stderr
    assert {r.data.tags["population"] for r in runs(tmp_path)} == {"1/1"}


@pytest.mark.e2e  # run.py -m; in process: the plan_groups and run_in_processes tests
def test_ctrl_c_stops_every_group_and_ends_the_runs_killed(tmp_path):
    proc, log = start_training(
        ["-m", "seed=0,1,2", "hydra.launcher.processes=2",
         *budget(steps=10**8, eval_every=10**8, episodes=2)],
        tmp_path,
    )  # fmt: skip
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=90)
    assert proc.returncode != 0
    found = runs(tmp_path)
    # Both groups were training (seeds 0, 1 | 2); none of their runs is left RUNNING.
    assert len(found) == 3 and {r.info.status for r in found} == {"KILLED"}, log.read_text()[-3000:]


def test_jobs_on_cuda_are_spread_over_the_gpus_one_process_each():
    from hydra_plugins.lwh_population_launcher.population_launcher import (
        CPU_MAX_MEMBERS,
        GPU_MAX_MEMBERS,
        PopulationLauncherConf,
        gpu_placement,
    )
    from hydra_plugins.lwh_population_launcher.processes import worker_env

    assert PopulationLauncherConf().max_members is None  # 16 on the CPU, 128 on CUDA
    assert (CPU_MAX_MEMBERS, GPU_MAX_MEMBERS) == (16, 128)
    assert gpu_placement(["cpu", "cpu"], 2) == (False, None)
    assert gpu_placement(["cuda:0", "cuda:0"], 1) == (True, None)  # one GPU: one process
    assert gpu_placement(["cuda:0"] * 3, 4) == (True, ["0", "1", "2", "3"])
    assert gpu_placement(["cuda:1", "cuda:0"], 2) == (True, None)  # pinned: left as named
    assert gpu_placement(["cuda:0", "cpu"], 2) == (False, None)
    assert gpu_placement([], 2) == (False, None)
    assert worker_env("forkserver", "3")["CUDA_VISIBLE_DEVICES"] == "3"
    assert worker_env("spawn", "1")["CUDA_VISIBLE_DEVICES"] == "1"
    assert worker_env("spawn") is None and worker_env("forkserver") == dict(os.environ)


@pytest.mark.e2e  # run.py -m with a worker killed -9; fast: the abandoned-run lookup below
def test_a_worker_killed_9_leaves_no_run_running(tmp_path):
    """The launcher that saw its worker die ends the worker's runs FAILED, the signal named;
    the same command again resumes them from their checkpoints into the same runs."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    args = [sys.executable, str(ROOT / "run.py"), "-m", "seed=0,1", "hydra.launcher.processes=2",
            *budget(steps=60_000, checkpoint_every=1600, eval_every=60_000, episodes=2, max_steps=40),
            f"hydra.sweep.dir={tmp_path / 'sweep'}"]  # fmt: skip
    with open(tmp_path / "log.txt", "w") as log:
        proc = subprocess.Popen(args, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, env=env)
    dirs = [tmp_path / "sweep" / d for d in ("0-lwh-senavo-s0", "1-lwh-senavo-s1")]
    deadline = time.monotonic() + 120  # tracked and checkpointed: the runs exist
    while not all((d / "checkpoints" / "last.pt").is_file() for d in dirs) and time.monotonic() < deadline:
        time.sleep(0.1)
    for d in dirs:
        os.kill(_pid_in_lock(d), signal.SIGKILL)
    proc.wait(timeout=120)
    out = (tmp_path / "log.txt").read_text()
    assert proc.returncode != 0 and "ended 1 run(s) left RUNNING by a process that died FAILED" in out, out[
        -3000:
    ]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert sorted(r.info.status for r in runs) == ["FAILED", "FAILED"]
    for run in runs:
        assert run.data.tags["failure"] == "its process died: its worker process exited with code -9"

    again = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert (again.stdout + again.stderr).count("its process died; resuming it") == 2
    after = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    assert sorted(r.info.run_id for r in after) == sorted(r.info.run_id for r in runs)  # the same runs
    for run in after:
        assert run.info.status == "FINISHED" and run.data.tags["resumed"] == "1"
        assert "failure" not in run.data.tags
        assert run.data.tags["lwh.earlier_failure"].startswith("its process died: ")
