"""Population-based training: at each interval the bottom of the population takes the top's
weights, optimizer state and (perturbed) settings; each copy is in the member's lineage; a
resumed PBT population makes the same choices and ends exactly where it would have."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from train_helpers import MEMBERS, make_cfg, member_jobs

import lwh.train.population as population
from lwh.algos.lwh import LwHRunner
from lwh.checkpoint import read_checkpoint
from lwh.config import ConfigError, validate
from lwh.train import hooks, train_population
from lwh.train.pbt import truncation

#: Four members; the toy objective knows the best: member 1.
FOUR = [*MEMBERS, (3, 0.35, 2e-5)]
TOY = [0.1, 0.9, 0.5, 0.3]
PBT = ["pbt=truncation", "pbt.interval=1600", "train.total_steps=4800"]


def test_truncation_pairs_the_bottom_with_a_better_member_of_the_top():
    rng = np.random.default_rng(0)
    assert truncation([0.1, 0.9, 0.5, 0.3], 0.25, rng) == [(0, 1)]
    assert truncation([0.5, 0.5, 0.5, 0.5], 0.25, rng) == []  # nobody scored higher
    pairs = truncation([0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.7, 0.1], 0.25, np.random.default_rng(1))
    assert sorted(loser for loser, _ in pairs) == [0, 7] and {w for _, w in pairs} <= {4, 5}
    assert truncation([0.3], 0.5, rng) == []


class _ToyEvaluate(hooks.Evaluate):
    """Evaluation replaced by the toy objective: member k scores TOY[k] at every evaluation."""

    def before_iteration(self, st):
        st.evaluated = None
        if st.steps < st.due["eval"]:
            return
        st.evaluated, st.evaluated_at = [], st.steps
        for m in st.members:
            metrics = {"eval/success_rate": TOY[FOUR.index(next(x for x in FOUR if x[0] == m.s.seed))]}
            m.tracker.log_metrics(metrics, st.steps)
            st.evaluated.append(metrics)
        st.due["eval"] += st.s.eval_every


@pytest.fixture
def toy(monkeypatch):
    real = hooks.standard_hooks

    def with_toy(artifacts=None):
        return [_ToyEvaluate() if isinstance(h, hooks.Evaluate) else h for h in real(artifacts)]

    monkeypatch.setattr(population, "standard_hooks", with_toy)
    copies = []
    real_copy = LwHRunner.copy_member

    def copy_member(self, src, dst):
        real_copy(self, src, dst)
        assert np.array_equal(self.net.state_dict(dst)["flat"], self.net.state_dict(src)["flat"])
        for key, value in self.opt.state_dict(src).items():
            assert np.array_equal(np.asarray(self.opt.state_dict(dst)[key]), np.asarray(value)), key
        copies.append((self.steps, src, dst))

    monkeypatch.setattr(LwHRunner, "copy_member", copy_member)
    return copies


def test_the_worst_member_takes_the_best_members_weights_and_perturbed_settings_each_interval(tmp_path, toy):
    outcomes = train_population(member_jobs(tmp_path, *PBT, members=FOUR), tmp_path)
    assert [o.status for o in outcomes] == ["FINISHED"] * 4
    # Intervals at 1600 and 3200 (4800 is the end): member 0 (0.1) copies member 1 (0.9) each time.
    assert [(src, dst) for _, src, dst in toy] == [(1, 0), (1, 0)]
    assert [step for step, _, _ in toy] == [1600, 3200]
    lineage = read_checkpoint(tmp_path / "m0/checkpoints/last.pt")["pbt_lineage"]
    assert [(e["step"], e["copied"], e["score"], e["copied_score"]) for e in lineage] == [
        (1600, "m1", 0.1, 0.9), (3200, "m1", 0.1, 0.9)
    ]  # fmt: skip
    sigma_1, beta_1 = MEMBERS[1][1], MEMBERS[1][2]
    first = lineage[0]["settings"]
    assert first["sigma_h"] / sigma_1 in (pytest.approx(0.8), pytest.approx(1.25))
    assert first["beta"] / beta_1 in (pytest.approx(0.8), pytest.approx(1.25))
    settings = read_checkpoint(tmp_path / "m0/checkpoints/last.pt")["runner"]["settings"]
    assert settings == lineage[-1]["settings"]  # its settings now are the last copy's
    for s in (1, 2, 3):  # the others kept theirs and have no lineage
        ckpt = read_checkpoint(tmp_path / f"m{s}/checkpoints/last.pt")
        assert "pbt_lineage" not in ckpt and ckpt["runner"]["settings"]["sigma_h"] == FOUR[s][1]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = {
        r.data.params["seed"]: r
        for r in client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    }
    assert json.loads(runs["0"].data.tags["pbt.lineage"]) == lineage
    history = client.get_metric_history(runs["0"].info.run_id, "pbt/sigma_h")
    assert [(m.step, m.value) for m in sorted(history, key=lambda m: m.step)] == [
        (1600, pytest.approx(first["sigma_h"])), (3200, pytest.approx(lineage[1]["settings"]["sigma_h"]))
    ]  # fmt: skip
    assert "pbt.lineage" not in runs["1"].data.tags


def test_lr_and_entropy_coef_are_copied_and_perturbed_and_the_copy_trains_with_them(tmp_path, toy):
    perturb = [*PBT, "pbt.perturb='lr,entropy_coef'", "train.total_steps=3200"]
    outcomes = train_population(member_jobs(tmp_path, *perturb, members=FOUR), tmp_path)
    assert [o.status for o in outcomes] == ["FINISHED"] * 4
    assert [(step, src, dst) for step, src, dst in toy] == [(1600, 1, 0)]
    (entry,) = read_checkpoint(tmp_path / "m0/checkpoints/last.pt")["pbt_lineage"]
    new = entry["settings"]
    # sigma_h and beta are member 1's, copied; lr and the entropy bonus its, perturbed.
    assert (new["sigma_h"], new["beta"]) == (MEMBERS[1][1], MEMBERS[1][2])
    assert new["lr"] / 1e-4 in (pytest.approx(0.8), pytest.approx(1.25))
    assert new["entropy_coef"] / 0.01 in (pytest.approx(0.8), pytest.approx(1.25))
    assert read_checkpoint(tmp_path / "m0/checkpoints/last.pt")["runner"]["settings"] == new
    assert read_checkpoint(tmp_path / "m1/checkpoints/last.pt")["runner"]["settings"]["lr"] == 1e-4
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = next(
        r
        for r in client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
        if r.data.params["seed"] == "0"
    )
    assert run.data.metrics["pbt/lr"] == pytest.approx(new["lr"])
    assert run.data.metrics["pbt/entropy_coef"] == pytest.approx(new["entropy_coef"])


@pytest.mark.parametrize("perturb", ["sigma_h,beta", "sigma_h,beta,lr,entropy_coef"])
def test_a_resumed_pbt_population_ends_exactly_where_it_would_have(tmp_path, toy, perturb):
    pbt = [*PBT, f"pbt.perturb='{perturb}'"]
    whole = train_population(member_jobs(tmp_path, *pbt, "tracking=none", members=FOUR, prefix="w"), tmp_path)
    assert [o.status for o in whole] == ["FINISHED"] * 4
    part = member_jobs(tmp_path, *pbt, "tracking=none", "train.total_steps=2400", members=FOUR, prefix="p")
    assert [o.status for o in train_population(part, tmp_path)] == ["FINISHED"] * 4
    again = member_jobs(tmp_path, *pbt, "tracking=none", members=FOUR, prefix="p")
    assert [o.status for o in train_population(again, tmp_path)] == ["FINISHED"] * 4
    for s, _, _ in FOUR:
        a = read_checkpoint(tmp_path / f"w{s}/checkpoints/last.pt")
        b = read_checkpoint(tmp_path / f"p{s}/checkpoints/last.pt")
        np.testing.assert_array_equal(a["runner"]["net"]["flat"], b["runner"]["net"]["flat"])
        assert a["runner"]["settings"] == b["runner"]["settings"]
        same = [{**e, "copied": e["copied"][1:]} for e in a.get("pbt_lineage", [])]  # w1 and p1: member 1
        assert same == [{**e, "copied": e["copied"][1:]} for e in b.get("pbt_lineage", [])]
    assert read_checkpoint(tmp_path / "p0/checkpoints/last.pt")["pbt_lineage"]  # it did copy


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["pbt=truncation", "pbt.quantile=0.7"], r"pbt.quantile=0.7 must be in \(0, 0.5\]"),
        (
            ["pbt=truncation", "pbt.perturb='sigma_h,gamma'"],
            "gamma cannot be perturbed; choose from sigma_h, beta, lr, entropy_coef",
        ),
        (["pbt=truncation", "pbt.factors='0.8,-1'"], "must be positive numbers"),
        (
            ["pbt=truncation", "algo=ddpgfd"],
            "which algo=ddpgfd does not; algorithms that do \\(sync runner\\): lwh, a3c$",
        ),
        (["pbt=truncation", "algo.runner=async"], "which algo=lwh with algo.runner=async does not"),
        (["pbt=truncation", "eval.every=2000000"], "shorter than eval.every=2000000"),
    ],
)
def test_bad_pbt_settings_are_refused_naming_them(overrides, message):
    with pytest.raises(ConfigError, match=message):
        validate(make_cfg(*overrides))


def test_a_pbt_population_is_not_halved_to_fill_the_cores():
    from hydra_plugins.lwh_population_launcher.population_launcher import plan_groups, plan_jobs

    assert plan_groups(["k"] * 4, 16, 2) == [[0, 1], [2, 3]]
    assert plan_groups(["k"] * 4, 16, 2, whole={0, 1, 2, 3}) == [[0, 1, 2, 3]]
    assert plan_groups(["k", "k", "j", "j"], 16, 4, whole={0, 1}) == [[0, 1], [2], [3]]
    assert plan_jobs(["k"] * 4, 16, 2, whole={0, 1, 2, 3}) == [[[0, 1, 2, 3]]]


@pytest.mark.e2e  # run.py -m killed -9 mid-population and run again
def test_a_pbt_sweep_killed_9_resumes_exactly(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from running import ROOT

    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    args = [sys.executable, str(ROOT / "run.py"), "-m", "+experiment=pbt_lwh", "seed=0", "pbt.interval=1600",
            "pbt.metric=eval/episode_length", "train.total_steps=32000", "train.checkpoint_every=1600",
            "eval.every=1600", "eval.episodes=4", "+env.overrides.max_steps=60"]  # fmt: skip

    def sweep(name: str, *more: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}.txt", "w")  # noqa: SIM115 - the process writes it
        return subprocess.Popen([*args, *more, f"hydra.sweep.dir={tmp_path / name}"], cwd=tmp_path, env=env,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip

    ref = sweep("ref", "tracking.experiment=ref")
    assert ref.wait(timeout=600) == 0, (tmp_path / "ref.txt").read_text()[-3000:]
    assert "Launching 4 jobs as 1 population(s) (sizes 4)" in (tmp_path / "ref.txt").read_text()
    proc = sweep("run")
    ckpt = tmp_path / "run" / "0-lwh-naive-s0" / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if read_checkpoint(ckpt)["runner"]["global_steps"] >= 8000:
                break
        except Exception:  # not written yet, or being replaced
            pass
        time.sleep(0.05)
    assert proc.poll() is None, (tmp_path / "run.txt").read_text()[-3000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    again = sweep("run2")
    assert again.wait(timeout=600) == 0, (tmp_path / "run2.txt").read_text()[-3000:]
    assert (tmp_path / "run2.txt").read_text().count("resuming the interrupted run in") == 4
    copies = 0
    for k, name in enumerate(("0-lwh-naive-s0", "1-lwh-naive-s0", "2-lwh-naive-s0", "3-lwh-naive-s0")):
        a = read_checkpoint(tmp_path / "ref" / name / "checkpoints" / "last.pt")
        b = read_checkpoint(tmp_path / "run" / name / "checkpoints" / "last.pt")
        np.testing.assert_array_equal(a["runner"]["net"]["flat"], b["runner"]["net"]["flat"])
        assert a["runner"]["settings"] == b["runner"]["settings"], k
        strip = lambda lineage: [{x: e[x] for x in e if x != "copied_run"} for e in lineage]  # noqa: E731
        assert strip(a.get("pbt_lineage", [])) == strip(b.get("pbt_lineage", [])), k
        copies += len(a.get("pbt_lineage", []))
    assert copies > 0  # it did exploit
