"""``hydra/sweeper=optuna`` end to end: a study's trials land as child runs of its parent, the
same command again adds none, a killed study goes on with no trial trained twice, and a bad
search space is refused before any trial starts."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from budget import budget
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e

#: A tiny POfD study: 4 trials of 20,000 steps on small demonstration sets.
STUDY = [
    "+experiment=tune_pofd", "hydra.sweeper.n_trials=4", "hydra.sweeper.batch_size=2",
    *budget(steps=20_000, checkpoint_every=2000, eval_every=10_000, episodes=2, max_steps=40),
    "algo.demo_transitions=2000",
]  # fmt: skip


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}


def _study(tmp_path: Path, *args: str, name: str = "s") -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", *STUDY, *args, f"hydra.sweep.dir={tmp_path / name}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900, env=_env(),
    )  # fmt: skip


def _runs(tmp_path: Path) -> tuple[list, list]:
    """The study's parent runs and trial runs in MLflow."""
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    found = client.search_runs([client.get_experiment_by_name("tune_pofd").experiment_id])
    parents = [r for r in found if r.data.tags.get("lwh.study_role") == "parent"]
    return parents, [r for r in found if r not in parents]


def _trials(tmp_path: Path) -> list:
    (summary,) = optuna.get_all_study_summaries(f"sqlite:///{tmp_path / 'optuna.db'}")
    study = optuna.load_study(study_name=summary.study_name, storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    return study.get_trials()


def test_a_study_lands_its_trials_under_one_parent_and_again_adds_none(tmp_path):
    out = _study(tmp_path)
    assert out.returncode == 0, out.stdout[-3000:]
    (parent,), trials = _runs(tmp_path)
    assert parent.info.status == "FINISHED" and parent.info.run_name.startswith("study tune_pofd-")
    assert sorted(int(r.data.tags["lwh.trial"]) for r in trials) == [0, 1, 2, 3]
    for r in trials:
        assert r.info.status == "FINISHED" and r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert r.data.tags["optuna.trial_state"] == "COMPLETE" and r.data.tags["lwh.sweep"] == "tune_pofd"
    assert [t.state.name for t in _trials(tmp_path)] == ["COMPLETE"] * 4
    assert parent.data.params["space.algo.lambda_1"].startswith('{"name": "FloatDistribution"')
    status = subprocess.run(
        [sys.executable, "-m", "experiments", "status", "tune_pofd"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, env=_env(),
    )  # fmt: skip
    assert status.returncode == 0, status.stderr
    assert f"study {parent.data.tags['lwh.study']} (finished): 4 of 4 trials ended (4 done)" in status.stdout
    assert "algo.disc_lr  algo.lambda_1" in status.stdout
    report = subprocess.run(
        [sys.executable, "-m", "analysis", "tuning", "--out", str(tmp_path / "tuning"), "--format", "png"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, env=_env(),
    )  # fmt: skip
    assert report.returncode == 0, report.stderr
    study = parent.data.tags["lwh.study"]
    assert (tmp_path / "tuning" / f"{study}_history.png").is_file()
    assert (
        f"| {study} | mean of the last 3 eval/success_rate | 4 | 0 | 0 |"
        in (tmp_path / "tuning" / "tuning.md").read_text()
    )

    again = _study(tmp_path, name="again")
    assert again.returncode == 0, again.stdout[-3000:]
    assert "4 of 4 trials done" in again.stdout and "Trials " not in again.stdout
    (parent2,), trials2 = _runs(tmp_path)
    assert parent2.info.run_id == parent.info.run_id and len(trials2) == 4
    assert len(_trials(tmp_path)) == 4


def test_a_killed_study_goes_on_with_no_trial_trained_twice(tmp_path):
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run.py"), "-m", *STUDY, f"hydra.sweep.dir={tmp_path / 'first'}"],
            cwd=tmp_path, stdout=f, stderr=subprocess.STDOUT, env=_env(), start_new_session=True,
        )  # fmt: skip
    deadline = time.monotonic() + 600
    # The first batch told, the second batch checkpointed: kill it all (-9, workers too).
    while time.monotonic() < deadline and proc.poll() is None:
        text = log.read_text()
        if "Trials 2, 3" in text and len(list((tmp_path / "first").glob("[23]-*/checkpoints/last.pt"))) == 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, log.read_text()[-3000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert sorted(t.state.name for t in _trials(tmp_path)) == ["COMPLETE", "COMPLETE", "RUNNING", "RUNNING"]

    out = _study(tmp_path, name="second")
    assert out.returncode == 0, out.stdout[-3000:]
    assert "2 of 4 trials done, 2 left unfinished by an earlier command: trained again" in out.stdout
    assert out.stdout.count("resuming the interrupted run in") == 2
    (parent,), trials = _runs(tmp_path)
    assert sorted(int(r.data.tags["lwh.trial"]) for r in trials) == [0, 1, 2, 3]  # no new run
    assert {r.info.status for r in trials} == {"FINISHED"}
    assert sorted(r.data.tags.get("resumed", "0") for r in trials) == ["0", "0", "1", "1"]
    assert [t.state.name for t in _trials(tmp_path)] == ["COMPLETE"] * 4
    assert parent.info.status == "FINISHED"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "+hydra.sweeper.params.algo.lamda={type: float, low: 0.1, high: 1}",
            "the config has no key algo.lamda",
        ),
        ("hydra.sweeper.params.algo.lambda_1.low=2.0", "algo.lambda_1: the range"),
        ("hydra.sweeper.params.algo.disc_lr.type=uniform", "type 'uniform' is not a"),
    ],
)
def test_a_bad_search_space_is_refused_before_any_trial(tmp_path, override, message):
    out = _study(tmp_path, override)
    assert out.returncode == 2 and "error: hydra.sweeper.params." in out.stdout and message in out.stdout, (
        out.stdout[-2000:]
    )
    assert not (tmp_path / "optuna.db").exists() and "Trials " not in out.stdout


def test_trials_that_repeat_another_trials_settings_train_once(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", "algo=lwh", "hydra/sweeper=optuna",
         "hydra.sweeper.n_trials=3",
         "+hydra.sweeper.params.sigma_h={type: categorical, choices: [0.4]}", "tracking.experiment=repeat",
         *budget(steps=3200, eval_every=1600, episodes=2, max_steps=40), f"hydra.sweep.dir={tmp_path / 's'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600, env=_env(),
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    assert "Trials 0, 1, 2: 1 job(s) (trials 1, 2 repeat another's settings)" in out.stdout
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    found = client.search_runs([client.get_experiment_by_name("repeat").experiment_id])
    assert len([r for r in found if "lwh.trial" in r.data.tags]) == 1
    assert [t.state.name for t in _trials(tmp_path)] == ["COMPLETE"] * 3
    assert len({t.value for t in _trials(tmp_path)}) == 1


def test_the_ddpgfd_preset_searches_its_whole_space(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", "+experiment=tune_ddpgfd", "hydra.sweeper.n_trials=2",
         *budget(steps=6000, eval_every=3000, episodes=2, max_steps=40), "algo.demo_transitions=2000",
         "algo.learning_starts=1000", "algo.buffer_size=10000", f"hydra.sweep.dir={tmp_path / 's'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600, env=_env(),
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    found = client.search_runs([client.get_experiment_by_name("tune_ddpgfd").experiment_id])
    trials = [r for r in found if "lwh.trial" in r.data.tags]
    assert len(trials) == 2 and {r.data.tags["optuna.trial_state"] for r in trials} == {"COMPLETE"}
    for r in trials:  # every searched key reached the run; per_beta anneals over the trial's budget
        assert {"algo.actor_lr", "algo.critic_lr", "algo.n_step", "algo.lambda_n", "algo.lambda_a",
                "algo.per_alpha", "algo.per_beta"} <= set(r.data.params)  # fmt: skip
        assert r.data.params["algo.per_beta_steps"] == "6000"
    (trial,) = [t for t in _trials(tmp_path) if t.number == 0]
    assert trial.params["algo.n_step"] in (1, 5, 10)
