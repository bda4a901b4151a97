"""Populations: K runs in one process follow their runs alone, fail alone, resume together,
and leave the tracked runs and files each would leave alone."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from train_helpers import MEMBERS, TINY, assert_equal_to_runs_alone, make_cfg, member_jobs

from lwh.algos import ALGOS, RunContext
from lwh.algos.lwh import LwHRunner
from lwh.checkpoint import read_checkpoint
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.train import Job, train, train_population


def _ctxs(prior: str, num_envs: int) -> list[RunContext]:
    base = RunContext(make_params("paper"), "sparse", prior, 0.4, False, NaiveLegs(), 5e-5, num_envs, 0)
    return [dataclasses.replace(base, seed=s, sigma_h=h, beta=b) for s, h, b in MEMBERS]


@pytest.mark.parametrize(("algo", "prior", "num_envs"), [("lwh", "naive", 16), ("a3c", "none", 4)])
def test_each_member_follows_its_run_alone_over_100_updates(algo, prior, num_envs):
    spec = ALGOS[algo]
    ctxs = _ctxs(prior, num_envs)
    pop = LwHRunner(spec.defaults, ctxs)
    pop_losses = [pop.iterate() for _ in range(100)]
    for k, ctx in enumerate(ctxs):
        alone = LwHRunner(spec.defaults, [ctx])
        losses = [alone.iterate()[0] for _ in range(100)]
        for key in ("loss/policy", "loss/value", "loss/entropy"):
            got = np.array([step[k][key] for step in pop_losses])
            want = np.array([step[key] for step in losses])
            # Identical arithmetic; only the float64 averaging of the metric over steps may
            # differ in the last bit.
            np.testing.assert_allclose(got, want, rtol=1e-12, err_msg=f"member {k} {key}")
        np.testing.assert_array_equal(pop.net.flat[k], alone.net.flat[0])
        mine, theirs = pop.state_dict(k), alone.state_dict(0)
        np.testing.assert_array_equal(mine["collector"]["env"]["goal"], theirs["collector"]["env"]["goal"])
        assert mine["collector"]["noise"] == theirs["collector"]["noise"]
        assert mine["collector"]["window"]["returns"] == pytest.approx(
            theirs["collector"]["window"]["returns"]
        )


def _client(tmp_path: Path) -> MlflowClient:
    return MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")


def test_a_non_finite_member_ends_failed_and_the_others_go_on(tmp_path, monkeypatch):
    import lwh.algos.handwritten as lwh_module

    original = lwh_module.lwh_loss_grad
    calls = {"n": 0}

    def poisoned(out, batch, cfg, entropy_coef=None):
        d_out, info = original(out, batch, cfg, entropy_coef)
        calls["n"] += 1
        if calls["n"] == 40 and out.shape[0] == 3:  # member 1's gradient goes NaN mid-run
            d_out[1] = np.nan
        return d_out, info

    monkeypatch.setattr(lwh_module, "lwh_loss_grad", poisoned)
    outcomes = train_population(member_jobs(tmp_path), tmp_path)
    assert [o.status for o in outcomes] == ["FINISHED", "FAILED", "FINISHED"]
    assert "lwh-senavo-s1" in str(outcomes[1].error) and "non-finite loss" in str(outcomes[1].error)
    assert not (tmp_path / "m1" / "result.json").exists() and (tmp_path / "m2" / "result.json").exists()
    client = _client(tmp_path)
    runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
    status = {r.data.params["seed"]: r.info.status for r in runs}
    assert status == {"0": "FINISHED", "1": "FAILED", "2": "FINISHED"}
    (failed,) = [r for r in runs if r.data.params["seed"] == "1"]
    assert "non-finite loss" in failed.data.tags["failure"]
    # The survivors went on exactly as runs alone (no poisoning there: K = 1).
    assert_equal_to_runs_alone(tmp_path, [MEMBERS[0], MEMBERS[2]])


def test_a_population_resumes_as_a_whole_and_a_member_alone(tmp_path):
    two = MEMBERS[:2]
    whole = train_population(
        member_jobs(tmp_path, "tracking=none", "prior=naive", members=two, prefix="w"), tmp_path
    )
    assert [o.status for o in whole] == ["FINISHED", "FINISHED"]
    part = member_jobs(
        tmp_path, "tracking=none", "prior=naive", "train.total_steps=1600", members=two, prefix="p"
    )
    assert [o.status for o in train_population(part, tmp_path)] == ["FINISHED", "FINISHED"]
    # Continue the population in place (a re-queued multirun), with the original budget.
    again = member_jobs(tmp_path, "tracking=none", "prior=naive", members=two, prefix="p")
    assert [o.status for o in train_population(again, tmp_path)] == ["FINISHED", "FINISHED"]
    for s, _, _ in two:
        a = read_checkpoint(tmp_path / f"w{s}/checkpoints/last.pt")["runner"]
        b = read_checkpoint(tmp_path / f"p{s}/checkpoints/last.pt")["runner"]
        assert a["global_steps"] == b["global_steps"] == 3200
        np.testing.assert_array_equal(a["net"]["flat"], b["net"]["flat"])
        np.testing.assert_array_equal(
            a["collector"]["prior"]["tol_ns_m"], b["collector"]["prior"]["tol_ns_m"]
        )
    # A member's checkpoint is a run's checkpoint: it resumes alone too.
    s, h, b = two[1]
    solo = make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}", "tracking=none", "prior=naive",
                    "train.total_steps=1600")  # fmt: skip
    train(solo, tmp_path / "solo")
    train(
        make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}", "tracking=none", "prior=naive"),
        tmp_path / "solo",
    )
    a = read_checkpoint(tmp_path / f"w{s}/checkpoints/last.pt")["runner"]["net"]["flat"]
    c = read_checkpoint(tmp_path / "solo/checkpoints/last.pt")["runner"]["net"]["flat"]
    np.testing.assert_array_equal(a, c)


def test_members_leave_the_runs_and_files_a_run_alone_leaves(tmp_path):
    pop_dir, solo_dir = tmp_path / "pop", tmp_path / "solo"
    pop_dir.mkdir()
    solo_dir.mkdir()
    outcomes = train_population(member_jobs(pop_dir, members=MEMBERS[:2]), pop_dir)
    assert [o.status for o in outcomes] == ["FINISHED", "FINISHED"]
    s, h, b = MEMBERS[1]
    train(make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}"), solo_dir / "m1", solo_dir, [f"seed={s}"])

    def run_of(root: Path, seed: int):
        client = _client(root)
        runs = client.search_runs([client.get_experiment_by_name("lwh").experiment_id])
        (run,) = [r for r in runs if r.data.params["seed"] == str(seed)]
        return client, run

    (pc, pr), (sc, sr) = run_of(pop_dir, 1), run_of(solo_dir, 1)
    assert pr.info.status == sr.info.status == "FINISHED"
    assert pr.info.run_name == sr.info.run_name == "lwh-senavo-s1"
    assert pr.data.params == sr.data.params
    assert set(pr.data.metrics) == set(sr.data.metrics)
    for key in sr.data.metrics:
        if key == "train/fps":
            continue
        got = [(m.step, m.value) for m in pc.get_metric_history(pr.info.run_id, key)]
        want = [(m.step, m.value) for m in sc.get_metric_history(sr.info.run_id, key)]
        assert [x for x, _ in got] == [x for x, _ in want], key
        np.testing.assert_allclose(
            [v for _, v in got], [v for _, v in want], rtol=1e-4, atol=1e-5, err_msg=key
        )

    def artifacts(client, run, path=None):
        out = set()
        for a in client.list_artifacts(run.info.run_id, path):
            out |= artifacts(client, run, a.path) if a.is_dir else {a.path}
        return out

    assert artifacts(pc, pr) == artifacts(sc, sr)
    assert pr.data.tags["population"] == "2/2" and sr.data.tags["population"] == "1/1"
    pop_files = {p.relative_to(pop_dir / "m1") for p in (pop_dir / "m1").rglob("*")}
    solo_files = {p.relative_to(solo_dir / "m1") for p in (solo_dir / "m1").rglob("*")}
    assert pop_files == solo_files
    pj, sj = (json.loads((d / "m1" / "result.json").read_text()) for d in (pop_dir, solo_dir))
    assert set(pj) == set(sj)
    assert {k: v for k, v in pj.items() if k.startswith("eval/")} == {
        k: v for k, v in sj.items() if k.startswith("eval/")
    }


def test_runs_that_cannot_share_form_separate_populations(tmp_path, monkeypatch):
    sizes = []
    original = LwHRunner.__init__

    def spy(self, cfg, ctxs):
        sizes.append((cfg.name, len(ctxs)))
        original(self, cfg, ctxs)

    monkeypatch.setattr(LwHRunner, "__init__", spy)
    jobs = [
        *member_jobs(tmp_path, "tracking=none", members=MEMBERS[:2]),
        Job(make_cfg(*TINY, "algo=a3c", "tracking=none"), tmp_path / "a3c"),
        Job(make_cfg(*TINY, "tracking=none", "train.num_envs=4"), tmp_path / "j4"),
        Job(make_cfg(*TINY, "tracking=none", "eval.episodes=0"), tmp_path / "bad"),
    ]
    outcomes = train_population(jobs, tmp_path)
    assert [o.status for o in outcomes] == ["FINISHED"] * 4 + ["FAILED"]
    assert "eval.episodes=0 must be >= 1" in str(outcomes[4].error)
    assert sorted(sizes) == [("a3c", 1), ("lwh", 1), ("lwh", 2)]


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_a_member_whose_actions_overflow_is_flagged_and_the_others_are_unaffected():
    ctxs = _ctxs("senavo", 4)[:2]
    pop = LwHRunner(ALGOS["lwh"].defaults, ctxs)
    alone = LwHRunner(ALGOS["lwh"].defaults, ctxs[:1])
    pop.net.params[1] *= np.float32(1e30)  # finite weights whose outputs overflow
    out = pop.iterate()
    assert all(np.isnan(v) for v in out[1].values()) and all(np.isfinite(v) for v in out[0].values())
    pop.remove([1])
    assert pop.members == 1
    for _ in range(3):
        pop.iterate()
    for _ in range(4):
        alone.iterate()
    np.testing.assert_array_equal(pop.net.flat[0], alone.net.flat[0])


def test_a_single_run_that_goes_non_finite_ends_failed(tmp_path, monkeypatch):
    import lwh.algos.handwritten as lwh_module

    original = lwh_module.lwh_loss_grad

    def poisoned(out, batch, cfg, entropy_coef=None):
        d_out, info = original(out, batch, cfg, entropy_coef)
        d_out[:] = np.nan
        return d_out, info

    monkeypatch.setattr(lwh_module, "lwh_loss_grad", poisoned)
    with pytest.raises(FloatingPointError, match=r"lwh-senavo-s0 .*non-finite loss at step 320"):
        train(make_cfg(*TINY), tmp_path / "run", tmp_path)
    (run,) = _client(tmp_path).search_runs([_client(tmp_path).get_experiment_by_name("lwh").experiment_id])
    assert run.info.status == "FAILED" and "non-finite loss" in run.data.tags["failure"]


def test_members_that_resume_at_different_steps_train_as_separate_populations(tmp_path, monkeypatch):
    sizes = []
    original = LwHRunner.__init__

    def spy(self, cfg, ctxs):
        sizes.append(len(ctxs))
        original(self, cfg, ctxs)

    two = MEMBERS[:2]
    train_population(member_jobs(tmp_path, "tracking=none", "train.total_steps=1600", members=two), tmp_path)
    s, h, b = two[0]  # member 0 alone goes on to 3200
    train(make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}", "tracking=none"), tmp_path / f"m{s}")
    monkeypatch.setattr(LwHRunner, "__init__", spy)
    outcomes = train_population(
        member_jobs(tmp_path, "tracking=none", "train.total_steps=4800", members=two), tmp_path
    )
    assert [o.status for o in outcomes] == ["FINISHED", "FINISHED"] and sizes == [1, 1]
    steps = [
        read_checkpoint(tmp_path / f"m{s}/checkpoints/last.pt")["runner"]["global_steps"] for s, _, _ in two
    ]
    assert steps == [4800, 4800]
