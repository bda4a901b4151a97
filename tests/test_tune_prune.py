"""A trial its study's pruner stops leaves its population: its run ends KILLED and tagged,
and its siblings go on exactly as their runs alone."""

from __future__ import annotations

import json

import optuna
from mlflow.tracking import MlflowClient
from train_helpers import MEMBERS, assert_equal_to_runs_alone, member_jobs

import lwh.tune.prune as prune
from lwh.tracking.tags import Progress
from lwh.train import train_population


def test_a_pruned_member_leaves_and_its_siblings_equal_their_runs_alone(tmp_path, monkeypatch):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    study = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    numbers = [study.ask().number for _ in MEMBERS]
    reported: list[tuple[int, int, float]] = []
    real_report = prune.TrialReporter.report

    def report(self, metrics, step):
        why = real_report(
            self, metrics, step
        )  # the real trial gets the value (and NopPruner-free median says go on)
        reported.append((self.number, step, metrics["eval/success_rate"]))
        return "pruned at step 1600 (test)" if (self.number, step) == (1, 1600) else why

    monkeypatch.setattr(prune.TrialReporter, "report", report)
    pruner = json.dumps({"name": "median", "n_startup_trials": 5, "metric": "eval/success_rate"})
    jobs = [
        job
        for k, s in enumerate(MEMBERS)
        for job in member_jobs(
            tmp_path, "sweep.study=s", f"sweep.trial={numbers[k]}", f"sweep.storage='{storage}'",
            f"sweep.pruner='{pruner}'", members=[s],
        )
    ]  # fmt: skip
    outcomes = train_population(jobs, tmp_path)
    assert [o.status for o in outcomes] == ["FINISHED", "KILLED", "FINISHED"]
    assert "trial 1 pruned at step 1600 (test)" in str(outcomes[1].error)
    assert sorted({(n, step) for n, step, _ in reported}) == [
        (0, 0),
        (0, 1600),
        (1, 0),
        (1, 1600),
        (2, 0),
        (2, 1600),
    ]
    # Each report reached its trial in the study's storage.
    trials = optuna.load_study(study_name="s", storage=storage).get_trials()
    assert [sorted(t.intermediate_values) for t in trials] == [[0, 1600], [0, 1600], [0, 1600]]

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    by_trial = {r.data.tags["lwh.trial"]: r for r in runs}
    assert by_trial["1"].info.status == "KILLED"
    assert by_trial["1"].data.tags["lwh.pruned"] == "pruned at step 1600 (test)"
    assert Progress.parse(by_trial["1"].data.tags["lwh.progress"]).steps == 1600  # where it stopped
    assert {by_trial["0"].info.status, by_trial["2"].info.status} == {"FINISHED"}
    assert not (tmp_path / "m1" / "result.json").exists()
    # The siblings went on exactly as runs alone.
    assert_equal_to_runs_alone(tmp_path, [MEMBERS[0], MEMBERS[2]])
