"""lwh.tracking.runs: one reader of MLflow stores. The sqlite fast path and the client (paged
past a small page size) give identical records in MLflow's order, with tag filters, views,
bad input refused early; read_tables gives the same rows both ways; previous_runs reads
through it."""

from __future__ import annotations

import math

import pytest
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

from analysis.synthetic import empty_store
from lwh.tracking.previous import previous_runs
from lwh.tracking.runs import (
    StoredRun,
    UnknownExperimentError,
    iter_runs,
    list_experiments,
    read_tables,
)
from lwh.tracking.tags import PROGRESS_TAG, RUN_DIR_TAG, RUN_KEY_TAG, SWEEP_TAG, Progress

T0 = 1_700_000_000_000  # ms


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Experiments a (7 active runs, one deleted), b (3 runs), gone (deleted); returns the URI
    and {name: run id}."""
    root = tmp_path_factory.mktemp("runs_store")
    uri = f"sqlite:///{empty_store(root / 'mlflow.db')}"
    client = MlflowClient(uri)
    a = client.create_experiment("a", artifact_location=(root / "art").as_uri())
    b = client.create_experiment("b", artifact_location=(root / "art").as_uri())
    client.delete_experiment(client.create_experiment("gone", artifact_location=(root / "art").as_uri()))
    ids = {}
    # (experiment, name, start offset s, sweep, status); r2 and r3 start at the same moment.
    plan = [
        (a, "r0", 0, "s1", "FINISHED"),
        (a, "r1", 10, "s1", "FAILED"),
        (a, "r2", 20, "s2", "RUNNING"),
        (a, "r3", 20, "s2", "KILLED"),
        (a, "r4", 30, "it's", "FINISHED"),
        (a, "r5", 40, None, "FINISHED"),
        (a, "r6", 50, "s1", "RUNNING"),
        (b, "q0", 5, "s1", "FINISHED"),
        (b, "q1", 15, None, "FINISHED"),
        (b, "q2", 25, "s1", "RUNNING"),
    ]
    for k, (exp, name, offset, sweep, status) in enumerate(plan):
        tags = {RUN_KEY_TAG: f"key{k % 3}", RUN_DIR_TAG: f"/runs/{name}"}
        if sweep is not None:
            tags[SWEEP_TAG] = sweep
        run = client.create_run(exp, start_time=T0 + 1000 * offset, run_name=name, tags=tags)
        rid = run.info.run_id
        client.log_batch(
            rid,
            metrics=[Metric("eval/success_rate", 0.1 * s + 0.01 * k, T0 + s, 1000 * s) for s in range(1, 4)]
            + [Metric("train/loss", 1.0 / s, T0 + s, 10 * s) for s in range(1, 6)],
            synchronous=True,
        )
        client.log_param(rid, "seed", str(k))
        client.log_param(rid, "algo", "lwh")
        beat = Progress(steps=100 * k, total=1000, fps=12.5, time=T0 // 1000 + 100 * k, start_steps=0)
        client.set_tag(rid, PROGRESS_TAG, beat.to_tag())
        if status != "RUNNING":
            client.set_terminated(rid, status=status, end_time=T0 + 1000 * offset + 500)
        ids[name] = rid
    client.log_metric(ids["r5"], "eval/nan", float("nan"), step=1)
    deleted = client.create_run(a, start_time=T0, run_name="deleted", tags={SWEEP_TAG: "s1"})
    client.delete_run(deleted.info.run_id)
    ids["deleted"] = deleted.info.run_id
    return uri, ids


def _without_nan(runs: list[StoredRun]) -> list[StoredRun]:
    """The records with NaN metrics as the string "nan" (NaN != NaN would fail equality)."""
    return [
        StoredRun(
            **{
                **r.__dict__,
                "metrics": {k: "nan" if math.isnan(v) else v for k, v in r.metrics.items()},
            }
        )
        for r in runs
    ]


def test_sqlite_and_the_paged_client_give_identical_records_in_mlflows_order(store):
    uri, ids = store
    direct = list(iter_runs(uri, ["a", "b"], via="sqlite"))
    paged = list(iter_runs(uri, ["a", "b"], via="client", page_size=3))  # 10 runs: 4 pages
    assert _without_nan(direct) == _without_nan(paged)
    # Newest start first; r2 and r3 started together: by run id.
    tied = sorted([ids["r2"], ids["r3"]])
    assert [r.run_id for r in direct] == [
        ids["r6"],
        ids["r5"],
        ids["r4"],
        ids["q2"],
        *tied,
        ids["q1"],
        ids["r1"],
        ids["q0"],
        ids["r0"],
    ]
    r1 = next(r for r in direct if r.name == "r1")
    assert (r1.experiment, r1.status, r1.start_time, r1.end_time) == ("a", "FAILED", T0 + 10_000, T0 + 10_500)
    assert r1.params == {"seed": "1", "algo": "lwh"}
    assert r1.metrics == {"eval/success_rate": pytest.approx(0.31), "train/loss": pytest.approx(0.2)}
    assert r1.tags[RUN_DIR_TAG] == "/runs/r1" and r1.tags[SWEEP_TAG] == "s1"
    assert r1.artifact_uri.endswith(f"/art/{ids['r1']}/artifacts")
    r5 = next(r for r in paged if r.name == "r5")
    assert math.isnan(r5.metrics["eval/nan"])


def test_a_tag_filter_selects_the_same_runs_both_ways_quotes_included(store):
    uri, ids = store
    for tags, names in [
        ({SWEEP_TAG: "s1"}, ["r6", "q2", "r1", "q0", "r0"]),
        ({SWEEP_TAG: "it's"}, ["r4"]),
        ({SWEEP_TAG: "s1", RUN_KEY_TAG: "key0"}, ["r6", "q2", "r0"]),
        ({SWEEP_TAG: "nothing"}, []),
    ]:
        for via, page_size in (("sqlite", 1000), ("client", 2)):
            found = iter_runs(uri, ["a", "b"], tags=tags, via=via, page_size=page_size)
            assert [r.name for r in found] == names, (tags, via)


def test_views_params_and_the_default_path(store):
    uri, ids = store
    for via in ("sqlite", "client"):
        (gone,) = iter_runs(uri, ["a"], view="deleted", via=via)
        assert gone.run_id == ids["deleted"]
        assert len(list(iter_runs(uri, ["a"], view="all", via=via))) == 8
        assert all(r.params == {} for r in iter_runs(uri, ["a"], params=False, via=via))
    assert [r.run_id for r in iter_runs(uri, ["b"])] == [ids["q2"], ids["q1"], ids["q0"]]
    assert list_experiments(uri) == list_experiments(uri, via="client") == ["Default", "a", "b"]


def test_an_unknown_or_deleted_experiment_is_named_with_those_there(store):
    uri, _ = store
    for via in ("sqlite", "client"):
        named = r"no experiment named 'gone', 'nope' in .*: Default, a, b$"
        with pytest.raises(UnknownExperimentError, match=named):
            iter_runs(uri, ["a", "gone", "nope"], via=via)  # at the call
        with pytest.raises(UnknownExperimentError) as err:
            read_tables(uri, ["nope"], via=via)
        assert err.value.available == ["Default", "a", "b"]


def test_bad_arguments_are_refused_at_the_call(store, tmp_path):
    uri, _ = store
    with pytest.raises(ValueError, match=r"view='live': must be one of active, deleted, all"):
        iter_runs(uri, ["a"], view="live")
    with pytest.raises(ValueError, match=r"via='sql': must be one of auto, sqlite, client"):
        iter_runs(uri, ["a"], via="sql")
    with pytest.raises(ValueError, match=r"page_size=0: must be at least 1"):
        iter_runs(uri, ["a"], page_size=0)
    with pytest.raises(ValueError, match=r"'http://host:5000' is not an sqlite store"):
        iter_runs("http://host:5000", ["a"], via="sqlite")
    missing = tmp_path / "none.db"
    with pytest.raises(FileNotFoundError, match="no MLflow store at"):
        iter_runs(f"sqlite:///{missing}", ["a"])
    assert not missing.exists()  # reading never creates a store


def test_read_tables_gives_the_same_rows_both_ways(store):
    uri, ids = store
    direct = read_tables(uri, ["a", "b"], via="sqlite")
    client = read_tables(uri, ["a", "b"], via="client", page_size=3, threads=2)
    assert direct.runs == client.runs  # both in MLflow's order
    assert sorted(direct.params) == sorted(client.params)
    assert sorted(direct.tags) == sorted(client.tags)

    def points(t):
        return sorted(
            (r, k, s, "nan" if v is None or math.isnan(v) else v, ts) for r, k, s, v, ts in t.metrics
        )

    assert points(direct) == points(client)
    assert len(direct.metrics) == 10 * (3 + 5) + 1
    (nan,) = [row for row in direct.metrics if row[1] == "eval/nan"]
    assert nan[0] == ids["r5"] and nan[3] is None  # a logged NaN: no value
    evals = read_tables(uri, ["b"], ["eval/"])
    assert sorted({row[1] for row in evals.metrics}) == ["eval/success_rate"] and len(evals.metrics) == 9
    assert read_tables(uri, ["b"], []).metrics == []
    # A prefix is not a LIKE pattern: '_' matches itself only.
    assert read_tables(uri, ["b"], ["train_"]).metrics == []


def test_previous_runs_are_a_keys_active_runs_newest_first(store, tmp_path):
    uri, ids = store
    found = previous_runs(uri, "a", "key0")
    assert [p.run_id for p in found] == [ids["r6"], ids["r3"], ids["r0"]]
    r3 = found[1]
    assert (r3.status, str(r3.run_dir), r3.start_time_ms) == ("KILLED", "/runs/r3", T0 + 20_000)
    assert r3.success_rate == pytest.approx(0.33)
    assert r3.last_seen_s == T0 / 1000 + 300  # its heartbeat, later than its start
    assert previous_runs(uri, "nope", "key0") == []
    missing = tmp_path / "new.db"
    assert previous_runs(f"sqlite:///{missing}", "a", "key0") == []
    assert not missing.exists()
