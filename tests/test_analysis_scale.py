"""A 100-run store loads (both read paths, the client's paged past a small page size), and the
fast synthetic writer stores runs as MlflowClient does."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.load import load
from analysis.synthetic import SynthRun, empty_store, eval_steps, params, write_client, write_sql


def _runs(n: int, train_points: int = 50) -> list[SynthRun]:
    steps = eval_steps(2_000_000, 500_000)
    runs = []
    for i in range(n):
        prior = ("senavo", "naive")[i % 2]
        p = params("lwh", prior, seed=i // 2, budget=2_000_000)
        success = [(s, round(min(1.0, 0.2 * k + 0.01 * i), 4)) for k, s in enumerate(steps)]
        train = [(20_000 * (k + 1), float(k)) for k in range(train_points)]
        runs.append(
            SynthRun("big", p, metrics={"eval/success_rate": success, "train/fps": train}, name=f"r{i}")
        )
    return runs


@pytest.fixture
def empty(tmp_path, pytestconfig):
    cache = getattr(pytestconfig, "cache", None)

    def make(name: str):
        return empty_store(tmp_path / name, cache.mkdir("analysis_mlflow") if cache else None)

    return make


def test_a_100_run_store_loads_through_both_paths(empty, tmp_path):
    path = empty("big.db")
    write_sql(path, _runs(100), tmp_path / "artifacts")
    ds = load(str(path), ["big"])
    assert len(ds.runs) == 100 and ds.runs["run_id"].is_unique
    assert len(ds.metrics) == 100 * (5 + 50)
    assert sorted(ds.runs["seed"].unique()) == list(range(50))
    paged = load(f"sqlite:///{path}", ["big"], via="client", page_size=30, metrics=["eval/"])  # 4 pages
    assert len(paged.runs) == 100
    pd.testing.assert_frame_equal(paged.runs, ds.runs)
    pd.testing.assert_frame_equal(
        paged.metrics, ds.metrics[ds.metrics["metric"] == "eval/success_rate"].reset_index(drop=True)
    )


def _by_config(ds):
    key = ds.runs.set_index("run_id")["run_name"]
    runs = ds.runs.drop(columns=["run_id", "artifact_uri"]).sort_values("run_name", ignore_index=True)
    metrics = ds.metrics.assign(run_id=ds.metrics["run_id"].map(key)).sort_values(
        ["run_id", "metric", "step"]
    )
    params = ds.params.assign(run_id=ds.params["run_id"].map(key)).sort_values(["run_id", "key"])
    return runs, metrics.reset_index(drop=True), params.reset_index(drop=True)


def test_the_sql_writer_stores_what_the_client_stores(empty, tmp_path):
    runs = _runs(4, train_points=3)
    runs[1].status, runs[2].status = "RUNNING", "FAILED"
    runs[3].metrics["eval/return"] = [(0, -1.5), (500_160, np.nan)]  # NaN is stored as is_nan
    a, b = empty("client.db"), empty("sql.db")
    write_client(f"sqlite:///{a}", runs, tmp_path / "a")
    write_sql(b, runs, tmp_path / "b")
    for x, y in zip(_by_config(load(str(a), ["big"])), _by_config(load(str(b), ["big"])), strict=True):
        pd.testing.assert_frame_equal(x, y)


def test_a_cell_whose_runs_all_failed_is_listed_not_drawn(empty, tmp_path):
    from analysis import figures, tables
    from analysis.cells import make_cells

    path = empty("failed.db")
    steps = eval_steps(2_000_000, 500_000)
    runs = [
        SynthRun("e", params("lwh", "senavo", 0), metrics={"eval/success_rate": [(s, 0.5) for s in steps]}),
        SynthRun("e", params("pofd", "senavo", 0), "FAILED", metrics={"eval/success_rate": [(0, 0.0)]}),
    ]
    write_sql(path, runs, tmp_path / "artifacts")
    ds = load(str(path), ["e"])
    cells = make_cells(ds)
    t = tables.table1(ds, cells)
    layout = tables.paper_layout(t, cells)
    assert layout.loc[0, "POfD"].startswith("no run averaged (") and "FAILED" in layout.loc[0, "POfD"]
    (panel,) = figures.fig4(ds, cells)
    pofd = panel.curves[1]
    assert pofd.legend() == "POfD (n=0; seed 0 missing, 1 failed, not shown)" and pofd.steps.size == 0
