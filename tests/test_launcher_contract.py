"""The population launcher keeps Hydra's job contract: every job runs through Hydra's ``run_job``
with the real task (job callbacks, ``hydra.job.env_set``, ``.hydra/`` files, JobReturns), each
lwh job is validated once (in the launcher's plan), and Hydra's own launcher test suites pass
for it."""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.utils import JobStatus
from hydra.experimental.callback import Callback
from hydra.test_utils.launcher_common_tests import (
    BatchedSweeperTestSuite,
    IntegrationTestSuite,
    LauncherTestSuite,
)
from mlflow.tracking import MlflowClient

from lwh.config import ConfigError, register_configs
from lwh.train import Gated, Job, plan, train, train_gated

ROOT = Path(__file__).resolve().parents[1]
TINY = ["train.total_steps=1280", "train.log_every=640", "eval.every=1280", "eval.episodes=2",
        "eval.trajectories=1", "+env.overrides.max_steps=40"]  # fmt: skip


class RecordingCallback(Callback):
    """Appends each job's start and end (with its JobReturn's status and value, the process
    and its ``LWH_PROBE``) to a JSON-lines file."""

    def __init__(self, path: str) -> None:
        self.path = path

    def _write(self, **record: object) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps({**record, "pid": os.getpid(), "probe": os.environ.get("LWH_PROBE")}) + "\n")

    def on_job_start(self, config, **kwargs) -> None:
        self._write(event="start", job=int(config.hydra.job.num))

    def on_job_end(self, config, job_return, **kwargs) -> None:
        value = job_return._return_value
        shown = value if job_return.status == JobStatus.COMPLETED else f"{type(value).__name__}: {value}"
        self._write(event="end", job=int(config.hydra.job.num), status=job_return.status.name, value=shown)


def records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def callback_overrides(path: Path) -> list[str]:
    return [
        f"+hydra.callbacks.record._target_={__name__}.RecordingCallback",
        f"+hydra.callbacks.record.path={path}",
    ]


def run_task():
    """run.py's task function (what Hydra's run_job calls), unwrapped from hydra.main."""
    spec = importlib.util.spec_from_file_location("lwh_run_py", ROOT / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main.__wrapped__


def rate_in(run_dir: Path) -> float:
    return json.loads((run_dir / "result.json").read_text())["eval/success_rate"]


def store_runs(db: Path) -> list:
    client = MlflowClient(f"sqlite:///{db}")
    return client.search_runs([client.get_experiment_by_name("lwh").experiment_id])


def test_the_gate_trains_the_calls_that_came_in_and_lets_them_go_innermost_first(tmp_path):
    """Three planned members, each job's call in its own thread: the second returns without
    calling train, so the population trains without it; the others get their own member's
    result, released in reverse order of their start."""
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfgs = [compose("config", overrides=[f"seed={k}", "tracking=none", *TINY]) for k in range(3)]
    dirs = [tmp_path / f"r{k}" for k in range(3)]
    planned = plan([Job(cfg, d) for cfg, d in zip(cfgs, dirs, strict=True)], tmp_path)
    assert planned.populations == [[0, 1, 2]]
    order: list[str] = []

    def call(k: int):
        def run() -> object:
            if k == 1:
                order.append("1 returned")
                return "no train"
            result = train(cfgs[k], dirs[k], tmp_path)
            order.append(f"{k} released")
            return result

        return run

    gated = [Gated(dirs[k], planned.members[k], call(k)) for k in range(3)]
    train_gated(gated, tmp_path)
    assert order == ["1 returned", "2 released", "0 released"]
    assert gated[1].answer is None and gated[1].returned == "no train"
    assert not (dirs[1] / "result.json").exists()
    for k in (0, 2):  # train returned its own member's final evaluation
        assert gated[k].answer.status == "FINISHED" and gated[k].raised is None
        assert gated[k].returned is gated[k].answer.result
        assert gated[k].returned["eval/success_rate"] == rate_in(dirs[k])


def test_an_in_process_population_validates_each_job_once_and_fires_its_callbacks(
    tmp_path, monkeypatch, hydra_sweep_runner
):
    """Four jobs (one with a bad config) run in this process: three train as one population;
    each job's callbacks fire once, with its JobReturn (the success rate, or the bad job's
    error); each job is validated once. Run again, the finished jobs are answered by the plan
    (validated once more each) and still go through run_job, returning the earlier rate."""
    for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    validated: list[object] = []
    planning = importlib.import_module("lwh.train.plan")  # (lwh.train.plan is also the function)
    validate = planning.validate
    monkeypatch.setattr(planning, "validate", lambda cfg: validated.append(cfg) or validate(cfg))
    task = run_task()
    log = tmp_path / "callbacks.jsonl"

    def sweep(name: str) -> None:
        overrides = ["sigma_h=0.2,0.3,0.4,-1", "hydra.launcher.processes=1", "hydra.mode=MULTIRUN"]
        overrides += [*TINY, *callback_overrides(log)]  # (the mode: as run.py -m sets it)
        runner = hydra_sweep_runner(
            calling_file=str(ROOT / "run.py"),
            calling_module=None,
            task_function=task,
            config_path="conf",
            config_name="config",
            overrides=overrides,
            temp_dir=tmp_path / name,
        )
        with pytest.raises(ConfigError, match=r"sigma_h=-1.0 must be > 0.0"), runner:
            pass  # the bad job fails the multirun, after the others ran

    sweep("first")
    assert len(validated) == 4  # one validation per job, in the launcher's plan
    dirs = sorted(p for p in (tmp_path / "first").iterdir() if p.is_dir())
    assert [d.name[:2] for d in dirs] == ["0-", "1-", "2-", "3-"]
    assert all((d / ".hydra" / "overrides.yaml").is_file() for d in dirs)  # run_job's, the bad job's too
    runs = store_runs(tmp_path / "mlflow.db")
    assert sorted(r.data.tags["population"] for r in runs) == ["1/3", "2/3", "3/3"]
    assert {r.info.status for r in runs} == {"FINISHED"}
    rates = [rate_in(d) for d in dirs[:3]]
    found = records(log)
    assert sorted(r["job"] for r in found if r["event"] == "start") == [0, 1, 2, 3]  # the bad one first
    ends = {r["job"]: r for r in found if r["event"] == "end"}
    assert sorted(ends) == [0, 1, 2, 3] and len(found) == 8  # once per job
    assert [(ends[j]["status"], ends[j]["value"]) for j in range(3)] == [("COMPLETED", r) for r in rates]
    assert ends[3]["status"] == "FAILED" and ends[3]["value"] == "ConfigError: sigma_h=-1.0 must be > 0.0"

    log.unlink()
    validated.clear()
    sweep("again")  # every good run finished before: the plan settles them
    assert len(validated) == 4
    assert len(store_runs(tmp_path / "mlflow.db")) == 3  # nothing trained again
    ends = {r["job"]: r for r in records(log) if r["event"] == "end"}
    assert [(ends[j]["status"], ends[j]["value"]) for j in range(3)] == [("COMPLETED", r) for r in rates]
    assert all((tmp_path / "again" / d.name / ".hydra" / "hydra.yaml").is_file() for d in dirs)


@pytest.mark.e2e  # two worker processes train
def test_env_set_applies_while_the_populations_train_and_splits_them_by_process(tmp_path):
    """``hydra.job.env_set`` names each job's MLflow store (by its sigma_h): the runs land in
    their own job's store (the variable is set while the population trains in its worker), and
    jobs whose env_set differs train in different populations and processes, although they
    would otherwise share one (they differ only in seed and sigma_h)."""
    excluded = ["seed", "sweep.args", "sweep.name", "sweep.variant", "sweep.cell"]
    excluded += [o.split("=")[0].lstrip("+") for o in TINY]
    log = tmp_path / "callbacks.jsonl"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", "seed=0,1", "sigma_h=0.3,0.4", *TINY,
         "hydra.launcher.processes=2", f"hydra.sweep.dir={tmp_path / 'sweep'}",
         f"hydra.job.config.override_dirname.exclude_keys=[{','.join(excluded)}]",
         "+hydra.job.env_set.MLFLOW_TRACKING_URI=sqlite:///${hydra.job.override_dirname}.db",
         "+hydra.job.env_set.LWH_PROBE=${hydra.job.override_dirname}", *callback_overrides(log)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600, env=env,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    assert "Launching 4 jobs as 2 population(s) (sizes 2,2) on 2 process(es)" in out.stdout
    assert sorted(p.name for p in tmp_path.glob("*.db")) == ["mlflow.db", "sigma_h=0.3.db", "sigma_h=0.4.db"]
    assert store_runs(tmp_path / "mlflow.db") == []  # the sweeper made the default store; no run is in it
    pids = {}
    for sigma in ("0.3", "0.4"):
        runs = store_runs(tmp_path / f"sigma_h={sigma}.db")
        assert sorted((r.data.params["sigma_h"], r.data.tags["population"]) for r in runs) == [
            (sigma, "1/2"),
            (sigma, "2/2"),
        ]
        logs = [(Path(r.data.tags["run_dir"]) / "run.log").read_text() for r in runs]
        (pid,) = {int(m) for text in logs for m in re.findall(r'threads: \{"pid": (\d+)', text)}
        pids[sigma] = pid
    assert pids["0.3"] != pids["0.4"] and os.getpid() not in pids.values()
    found = records(log)
    starts, ends = [r for r in found if r["event"] == "start"], [r for r in found if r["event"] == "end"]
    assert len(starts) == len(ends) == 4
    # Each job's callbacks in its population's worker; on_job_start within its env_set.
    assert sorted((pids[r["probe"].removeprefix("sigma_h=")], r["job"]) for r in starts) == sorted(
        (r["pid"], r["job"]) for r in ends
    )
    assert {r["status"] for r in ends} == {"COMPLETED"}


# Hydra's own launcher suites, as Hydra's launcher plugins run them. Their apps are not lwh's:
# the launcher runs their jobs one by one through run_job, in worker processes where there are
# several (hydra.launcher.processes=2) and here where there is one.
@pytest.fixture
def hydra_defaults(hydra_restore_singletons):
    """Hydra's process-wide state as a fresh process has it, for Hydra's own suites: no
    version base given yet (an earlier test's ``version_base="1.3"``, in this module or
    another on the same worker, would turn off the working-directory change they expect);
    restored afterwards."""
    from hydra.core.singleton import Singleton
    from hydra.version import VersionBase

    Singleton._instances.pop(VersionBase, None)  # a new one is made on first use, unset
    yield


#: In process (make test), and in two worker processes (e2e: each case starts a fork server).
PROCESSES = [
    pytest.param(["hydra.launcher.processes=1"], id="in-process"),
    pytest.param(
        ["hydra.launcher.processes=2", "hydra.launcher.start_method=forkserver"],
        id="2-processes",
        marks=pytest.mark.e2e,
    ),
]
BATCHED = ["hydra/sweeper=basic", "hydra.sweeper.max_batch_size=2"]


@pytest.fixture
def launcher_name() -> str:
    return "population"


@pytest.fixture(params=PROCESSES)
def overrides(request) -> list[str]:
    return request.param


@pytest.mark.usefixtures("hydra_defaults")
class TestPopulationLauncher(LauncherTestSuite):
    """Hydra's LauncherTestSuite (every case applies)."""


@pytest.mark.usefixtures("hydra_defaults")
@pytest.mark.parametrize(
    "overrides", [pytest.param([*BATCHED, *p.values[0]], id=p.id, marks=p.marks) for p in PROCESSES]
)
class TestPopulationLauncherBatched(BatchedSweeperTestSuite):
    """Hydra's BatchedSweeperTestSuite: three batches of two jobs, each batch its own launch."""


@pytest.mark.parametrize(
    "task_launcher_cfg, extra_flags",
    [
        (
            {"defaults": [{"override hydra/launcher": "population"},
                          {"override hydra/hydra_logging": "hydra_debug"},
                          {"override hydra/job_logging": "disabled"}]},
            ["-m", "hydra.launcher.processes=1"],
        ),
    ],
)  # fmt: skip
@pytest.mark.e2e  # each case runs one of Hydra's apps as a subprocess
@pytest.mark.usefixtures("hydra_defaults")
class TestPopulationLauncherIntegration(IntegrationTestSuite):
    """Hydra's IntegrationTestSuite: its apps (task name, output and working directories,
    the original working directory) run as Hydra's launchers run them."""
