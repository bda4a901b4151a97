"""A sweep's job in process (``train(..., reuse=True)``, as ``run.py -m`` calls it in each
job): a run interrupted after a checkpoint resumes into the same MLflow run and ends where
an uninterrupted run ends, bit for bit; a finished run is skipped; a failed one is trained
anew. The same checks through ``run.py`` subprocesses, ``kill -9`` and every launcher are in
test_sweep_resume.py and test_cli.py (``e2e``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from budget import tiny
from mlflow.tracking import MlflowClient
from train_helpers import make_cfg

from lwh.algos.lwh import LwHRunner
from lwh.checkpoint import read_checkpoint
from lwh.train import train

#: 1280 steps, a checkpoint every 640 (one sync iteration is 16 envs x 20 steps = 320).
ARGS = [*tiny(checkpoint_every=640, eval_every=640), "prior=naive"]


@pytest.fixture
def launch(tmp_path, monkeypatch) -> Path:
    """A launch directory with its own sqlite store, and no MLflow settings from outside."""
    for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _runs(launch: Path) -> list:
    client = MlflowClient(f"sqlite:///{launch / 'mlflow.db'}")
    return client.search_runs([client.get_experiment_by_name("lwh").experiment_id])


def _interrupt_at(monkeypatch, call: int) -> None:
    """The runner's ``call``-th iteration raises KeyboardInterrupt (Ctrl-C mid-run)."""
    original, calls = LwHRunner.iterate, {"n": 0}

    def interrupted(self):
        calls["n"] += 1
        if calls["n"] == call:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(LwHRunner, "iterate", interrupted)


def test_an_interrupted_job_resumes_into_its_run_and_ends_as_an_uninterrupted_one(launch, monkeypatch):
    whole = train(make_cfg(*ARGS, "tracking=none"), run_dir=launch / "whole", launch_dir=launch)

    with monkeypatch.context() as m:
        _interrupt_at(m, 3)  # after the checkpoint at 640 steps (iteration 2), before 1280
        with pytest.raises(KeyboardInterrupt):
            train(make_cfg(*ARGS), run_dir=launch / "a", launch_dir=launch, reuse=True)
    (killed,) = _runs(launch)
    assert killed.info.status == "KILLED"
    assert read_checkpoint(launch / "a/checkpoints/last.pt")["runner"]["global_steps"] == 640
    # kill -9 leaves the run RUNNING, with no process holding its lock: the same case.
    MlflowClient(f"sqlite:///{launch / 'mlflow.db'}").update_run(killed.info.run_id, status="RUNNING")

    resumed = train(make_cfg(*ARGS), run_dir=launch / "b", launch_dir=launch, reuse=True)
    (run,) = _runs(launch)
    assert run.info.run_id == killed.info.run_id and run.info.status == "FINISHED"
    assert run.data.tags["resumed"] == "1"
    assert Path(run.data.tags["run_dir"]) == launch / "a" and not (launch / "b").exists()
    assert resumed == whole
    a = read_checkpoint(launch / "a/checkpoints/last.pt")["runner"]
    ref = read_checkpoint(launch / "whole/checkpoints/last.pt")["runner"]
    assert a["global_steps"] == ref["global_steps"] == 1280
    np.testing.assert_array_equal(a["net"]["flat"], ref["net"]["flat"])
    steps = [m.step for m in MlflowClient(f"sqlite:///{launch / 'mlflow.db'}").get_metric_history(
        run.info.run_id, "eval/success_rate")]  # fmt: skip
    assert steps == [0, 640, 1280]


def test_a_finished_job_is_skipped_and_a_failed_one_trained_anew(launch):
    first = train(make_cfg(*ARGS), run_dir=launch / "a", launch_dir=launch, reuse=True)
    again = train(make_cfg(*ARGS), run_dir=launch / "b", launch_dir=launch, reuse=True)
    assert again == first and not (launch / "b").exists()
    (run,) = _runs(launch)
    MlflowClient(f"sqlite:///{launch / 'mlflow.db'}").set_terminated(run.info.run_id, "FAILED")
    anew = train(make_cfg(*ARGS), run_dir=launch / "c", launch_dir=launch, reuse=True)
    assert anew == first  # the same config and seed: the same run again
    assert sorted(r.info.status for r in _runs(launch)) == ["FAILED", "FINISHED"]
