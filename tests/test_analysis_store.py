"""The analysis package on a real sqlite MLflow store of synthetic runs with known values.

The Table I-like experiment (with runs still training, a missing seed, a FAILED and a KILLED
run) is written through MlflowClient, as training writes it; the Fig. 6-, 7- and 8-like ones,
there for the panel layouts, straight into the same tables (``write_sql``, checked against the
client in test_analysis_scale.py). Every number asserted below follows from the curves here.
"""

from __future__ import annotations

import json
import zipfile

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from analysis import figures, plots, stats, tables
from analysis.cells import make_cells
from analysis.cli import main
from analysis.export import read_export, read_exports
from analysis.load import UnknownExperimentError, load, on_grid
from analysis.synthetic import SynthRun, empty_store, eval_steps, flight, params, write_client, write_sql

BUDGET = 14_000_000
EVERY = 3_500_000
STEPS = eval_steps(BUDGET, EVERY)  # 0, 3500160, 7000160, 10500160, 14000000

#: success-rate curves per (algo, prior, seed) of experiment t1, at STEPS
T1 = {
    ("lwh", "senavo", 0): [0.0, 0.5, 1.0, 0.95, 0.9],
    ("lwh", "senavo", 1): [0.0, 0.4, 0.9, 0.95, 0.8],
    ("lwh", "senavo", 2): [0.0, 0.6, 0.8, 1.0, 1.0],
    ("lwh", "naive", 0): [0.0, 0.3, 0.6, 0.9, 0.7],
    ("lwh", "naive", 1): [0.0, 0.2, 0.7, 0.8, 0.9],
    ("lwh", "naive", 2): [0.0, 0.4, None, 0.7, 0.8],  # the 7e6 evaluation is missing
    ("pofd", "senavo", 0): [0.0, 0.8, 0.5, 0.4, 0.4],
    ("pofd", "senavo", 1): [0.0, 0.7, 0.6, 0.5, 0.5],
    ("pofd", "senavo", 2): [0.0, 0.6, 0.6, 0.6, 0.6],
    ("pofd", "naive", 0): [0.0, 0.5, 0.3, 0.2, 0.2],
    ("pofd", "naive", 1): [0.0, 0.4, 0.4, 0.4, 0.4],
    ("a3c", "none", 0): [0.0] * 5,
    ("a3c", "none", 1): [0.0] * 5,
    ("a3c", "none", 2): [0.0] * 5,
}
#: DDPGfD still training: up to 7e6 of 1.4e7 steps
DDPGFD = {0: [0.0, 0.0, 0.0], 1: [0.0, 0.0, 0.1], 2: [0.0, 0.1, 0.2]}
SIGMAS = [0.2, 0.3, 0.4, 0.5]
BETAS_F6 = [1e-5, 1e-4]


def _curve(values, steps=STEPS, extra=None):
    pts = [(s, v) for s, v in zip(steps, values, strict=False) if v is not None]
    out = {"eval/success_rate": pts, "eval/return": [(s, 10 * v - 1) for s, v in pts]}
    out["eval/crash_rate"] = [(s, 1 - v) for s, v in pts]
    out["train/episode_return"] = [(s, 0.1) for s in range(20_000, 200_001, 20_000)]
    return out | (extra or {})


def _t1_runs():
    runs = []
    t = 1_700_000_000_000
    for (algo, prior, seed), values in T1.items():
        p = params(algo, prior, seed, budget=BUDGET, eval_every=EVERY)
        traj = None
        if algo == "lwh" and seed == 0:
            traj = {f"episode_{k}": flight(p, k) for k in range(4)}
            traj["success"] = np.array([True, False, True, True])
        tags = {"git.commit": "c0ffee" + "0" * 34, "lwh.cell": f"seed={seed}"}
        name = f"{algo}-{prior}-s{seed}"
        runs.append(
            SynthRun("t1", p, metrics=_curve(values), tags=tags, trajectories=traj, name=name, start_time=t)
        )
    for seed, values in DDPGFD.items():
        p = params("ddpgfd", "senavo", seed, budget=BUDGET, eval_every=EVERY, update=None)
        runs.append(
            SynthRun("t1", p, "RUNNING", _curve(values), name=f"ddpgfd-s{seed}", start_time=t + len(runs))
        )
    # A FAILED POfD seed 2 (it would raise the Naive-Pri mean if averaged in) and an older KILLED LwH seed 0.
    failed = params("pofd", "naive", 2, budget=BUDGET, eval_every=EVERY)
    runs.append(SynthRun("t1", failed, "FAILED", _curve([0.0, 1.0]), name="pofd-naive-s2", start_time=t - 5))
    killed = params("lwh", "senavo", 0, budget=BUDGET, eval_every=EVERY)
    runs.append(
        SynthRun("t1", killed, "KILLED", _curve([0.0, 0.0]), name="lwh-senavo-s0-old", start_time=t - 9)
    )
    return runs


def _figure_runs():
    runs = []
    for prior in ("senavo", "naive"):
        for s in SIGMAS:
            for b in BETAS_F6:
                p = params("lwh", prior, 0, sigma_h=s, beta=b, budget=2_000_000)
                runs.append(
                    SynthRun("f6", p, metrics=_curve([0.0, s, s, s, s], eval_steps(2_000_000, 500_000)))
                )
            if s in (0.2, 0.4):
                p = params("lwh", prior, 0, sigma_h=s, beta=0.0, budget=2_000_000)
                runs.append(
                    SynthRun(
                        "f7", p, metrics=_curve([0.0, 0.1, 0.1, 0.1, 0.1], eval_steps(2_000_000, 500_000))
                    )
                )
            if s in (0.3, 0.4):
                p = params("lwh", prior, 0, sigma_h=s, reward="dense", budget=2_000_000)
                runs.append(
                    SynthRun(
                        "f8", p, metrics=_curve([0.0, 0.5, 0.9, 0.9, 0.9], eval_steps(2_000_000, 500_000))
                    )
                )
    p = params("a3c", "none", 0, reward="dense", budget=2_000_000)
    runs.append(SynthRun("f8", p, metrics=_curve([0.0, 0.6, 0.8, 0.9, 0.9], eval_steps(2_000_000, 500_000))))
    # Experiment rs: seed 0 trained before algo.policy_loss and algo.reward_scale existed,
    # seeds 1 and 2 after, at their neutral values; and a cell at reward_scale 0.01.
    later = {"algo.policy_loss": "a2c", "algo.reward_scale": 1.0}
    for seed, extra in ((0, {}), (1, later), (2, later)):
        p = params("a3c", "none", seed, reward="dense", budget=2_000_000, **extra)
        runs.append(SynthRun("rs", p, metrics=_curve([0.0, 0.1 * seed] * 2, eval_steps(2_000_000, 500_000))))
    for seed in (0, 1, 2):
        p = params(
            "a3c", "none", seed, reward="dense", budget=2_000_000, **(later | {"algo.reward_scale": 0.01})
        )
        runs.append(SynthRun("rs", p, metrics=_curve([0.0, 0.5] * 2, eval_steps(2_000_000, 500_000))))
    return runs


@pytest.fixture(scope="module")
def store(tmp_path_factory, pytestconfig):
    root = tmp_path_factory.mktemp("analysis_store")
    cache = getattr(pytestconfig, "cache", None)  # MLflow's migrations take ~10 s: made once, then copied
    path = empty_store(root / "mlflow.db", cache.mkdir("analysis_mlflow") if cache else None)
    uri = f"sqlite:///{path}"
    write_client(uri, _t1_runs(), root / "artifacts")
    write_sql(path, _figure_runs(), root / "artifacts")
    return uri


@pytest.fixture(scope="module")
def t1(store):
    ds = load(store, ["t1"])
    return ds, make_cells(ds)


def _cell(cells, algo, prior):
    (cell,) = [c for c in cells if c.config["algo"] == algo and c.config["prior"] == prior]
    return cell


# -- load ----------------------------------------------------------------------------------------------


def test_load_reads_every_run_and_both_paths_agree(store):
    ds = load(store, ["t1", "f6"])
    assert len(ds.runs) == 19 + 16
    assert set(ds.runs["status"]) == {"FINISHED", "RUNNING", "FAILED", "KILLED"}
    ddpgfd = ds.runs[ds.runs["algo"] == "ddpgfd"]
    assert (ddpgfd["update"] == "-").all()  # DDPGfD logs no algo.update
    assert set(ds.frame.columns) >= {
        "algo",
        "prior",
        "sigma_h",
        "beta",
        "seed",
        "budget",
        "metric",
        "step",
        "value",
    }
    via_client = load(store, ["t1", "f6"], via="client", page_size=7)  # 37 runs: 6 pages
    pd.testing.assert_frame_equal(ds.runs, via_client.runs)
    pd.testing.assert_frame_equal(ds.metrics, via_client.metrics)
    pd.testing.assert_frame_equal(ds.params, via_client.params)
    only_eval = load(store, ["t1"], metrics=["eval/success"])
    assert set(only_eval.metrics["metric"]) == {"eval/success_rate"}


def test_unknown_experiment_fails_and_lists_the_others(store, capsys, tmp_path):
    with pytest.raises(UnknownExperimentError, match=r"'nope'.*f6, f7, f8, rs, t1"):
        load(store, ["t1", "nope"])
    assert main(["table1", "--tracking-uri", store, "--experiment", "nope"]) == 2
    err = capsys.readouterr().err
    assert "no experiment named 'nope'" in err and "Default, f6, f7, f8, rs, t1" in err
    assert main(["fig6", "--tracking-uri", store]) == 2  # its default experiment, fig6, is not there
    assert "no experiment named 'fig6'" in capsys.readouterr().err
    assert main(["table1", "--tracking-uri", str(tmp_path / "none.db")]) == 2
    assert "no MLflow store at" in capsys.readouterr().err


def test_grid_snaps_steps_and_fills_gaps_forward(t1):
    ds, _ = t1
    g = on_grid(ds, "eval/success_rate")
    assert set(g["step"]) == {0, 3_500_000, 7_000_000, 10_500_000, 14_000_000}
    rid = ds.runs.loc[
        (ds.runs["prior"] == "naive") & (ds.runs["seed"] == 2) & (ds.runs["algo"] == "lwh"), "run_id"
    ]
    row = g[(g["run_id"] == rid.iloc[0]) & (g["step"] == 7_000_000)].iloc[0]
    assert row["filled"] and row["value"] == 0.4  # the 3.5e6 value carried forward
    running = ds.runs.loc[ds.runs["algo"] == "ddpgfd", "run_id"]
    assert g[g["run_id"].isin(running)]["step"].max() == 7_000_000  # never filled past a run's end


# -- Table I --------------------------------------------------------------------------------------------


def test_table1_values_intervals_and_paper_columns(t1):
    ds, cells = t1
    t = tables.table1(ds, cells).set_index("label")
    lwh = t.loc["LwH, SenAvo-Pri"]
    assert lwh["n"] == 3 and lwh["seeds"] == "0 1 2"
    assert lwh["final_mean"] == pytest.approx(0.9) and lwh["final_iqm"] == pytest.approx(0.9)
    # Three seeds: each extreme resample has probability 1/27 > 2.5%, so the interval is [min, max].
    assert (lwh["final_low"], lwh["final_high"]) == pytest.approx((0.8, 1.0))
    assert lwh["best_mean"] == pytest.approx((1.0 + 0.95 + 1.0) / 3)
    assert lwh["final_per_seed"] == "0.90 0.80 1.00"
    assert (lwh["paper"], lwh["paper_statistic"]) == (0.97, "final")
    pofd = t.loc["POfD, SenAvo-Pri"]
    assert pofd["final_mean"] == pytest.approx(0.5) and pofd["best_mean"] == pytest.approx(0.7)
    assert (pofd["paper"], pofd["paper_statistic"]) == (0.76, "max")
    assert t.loc["A3C, no prior", "paper"] == 0.0
    layout = tables.paper_layout(tables.table1(ds, cells), cells).set_index("prior")
    assert layout.loc["SenAvo-Pri", "POfD"] == "0.70 [0.60, 0.80] (max)"  # POfD: its best, as the paper
    assert layout.loc["SenAvo-Pri", "POfD: paper"] == "0.76 (max)"
    assert layout.loc["Naive-Pri", "LwH"].startswith("0.80 [0.70, 0.90]")
    assert layout.loc["Naive-Pri", "A3C"] == layout.loc["SenAvo-Pri", "A3C"]  # A3C in every row
    better = tables.improvements(ds, cells).set_index(["prior", "y"])
    assert better.loc[("SenAvo-Pri", "POfD"), "p"] == 1.0
    x = np.array([0.7, 0.9, 0.8])  # LwH Naive-Pri finals against POfD Naive-Pri's 0.2, 0.4
    assert (
        better.loc[("Naive-Pri", "POfD"), "p"]
        == stats.probability_of_improvement(x, np.array([0.2, 0.4]))
        == 1.0
    )


def test_settings_added_later_at_their_neutral_value_keep_older_runs_in_the_cell(store):
    ds = load(store, ["rs"])
    cells = make_cells(ds)
    assert sorted((c.seeds, c.variant.get("algo.reward_scale", "-")) for c in cells) == [
        ([0, 1, 2], "-"),
        ([0, 1, 2], "0.01"),
    ]
    legends = sorted(c.label for p in figures.fig8(ds, cells)[0] for c in p.curves)
    assert legends == ["A3C, algo.reward_scale=0.01"] * 2 + ["A3C, algo.reward_scale=1.0"] * 2  # 2 panels


def test_table2_logged_values_beside_the_papers_and_settings_added_later(t1, store):
    ds, cells = t1
    lwh = [rid for c in cells if c.config["algo"] == "lwh" for rid in c.run_ids]
    t = tables.table2(ds, lwh).set_index("param")
    assert len(lwh) == 6
    assert t.loc["algo.lr", ["logged", "match"]].tolist() == ["0.0001 (6 runs)", "yes"]
    assert t.loc["eval.episodes", ["paper", "logged", "match"]].tolist() == ["100", "8 (6 runs)", "DIFFERS"]
    # Logged by none of these runs: they ran at its neutral value, 1.0, the paper's.
    assert t.loc["algo.reward_scale", ["logged", "runs", "match"]].tolist() == [
        "1.0 (6 runs, 6 from before the setting)",
        6,
        "yes",
    ]
    ddpgfd = [rid for c in cells if c.config["algo"] == "ddpgfd" for rid in c.run_ids]
    t = tables.table2(ds, ddpgfd).set_index("param")  # DDPGfD's learner has no reward scale
    assert t.loc["algo.reward_scale", ["logged", "runs", "match"]].tolist() == ["", 0, "not logged"]
    rs = load(store, ["rs"])
    t = tables.table2(rs, list(rs.runs["run_id"])).set_index("param")
    assert t.loc["algo.reward_scale", ["logged", "match"]].tolist() == [
        "0.01 (3 runs), 1.0 (3 runs, 1 from before the setting)",
        "DIFFERS",
    ]


def test_partial_missing_and_failed_runs_are_shown_not_averaged(t1):
    ds, cells = t1
    pofd = _cell(cells, "pofd", "naive")
    assert pofd.seeds == [0, 1] and pofd.missing_seeds == [2]
    assert list(pofd.failed["status"]) == ["FAILED"]
    t = tables.table1(ds, cells).set_index("label")
    assert t.loc["POfD, Naive-Pri", "final_mean"] == pytest.approx(0.3)  # 0.2, 0.4; not the failed 1.0
    assert "FAILED" in t.loc["POfD, Naive-Pri", "not_averaged"]
    lwh = _cell(cells, "lwh", "senavo")
    assert lwh.n == 3 and list(lwh.excluded["status"]) == ["KILLED"]
    ddpgfd = t.loc["DDPGfD, SenAvo-Pri"]
    assert ddpgfd["partial"] and ddpgfd["n_running"] == 3 and ddpgfd["steps_reached"] == 7_000_160
    assert ddpgfd["final_mean"] == pytest.approx(0.1)
    lines = "\n".join(tables.failed_lines(cells))
    assert "seed 2, FAILED" in lines and "no run for seed(s) 2" in lines and "KILLED" in lines
    assert lines.count("RUNNING: drawn as far as it got") == 3
    legends = {c.label: c.legend() for p in figures.fig4(ds, cells) for c in p.curves}
    assert legends["POfD"].endswith("(n=2; seed 2 missing, 1 failed, not shown)")
    assert legends["DDPGfD"] == "DDPGfD (n=3; 3 running, at 7.0e6 of 1.4e7 steps)"
    finished = make_cells(ds, finished_only=True)
    assert _cell(finished, "ddpgfd", "senavo").n == 0


# -- figures ----------------------------------------------------------------------------------------------


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_fig4_panels_per_prior_curves_per_algorithm(t1):
    ds, cells = t1
    fig, axes = plots.plot_fig4(figures.fig4(ds, cells), "footer")
    assert axes.shape == (1, 2)
    assert [ax.get_title() for ax in axes[0]] == ["(a) Trained with SenAvo-Pri", "(b) Trained with Naive-Pri"]
    assert _legend(axes[0, 0]) == [
        "LwH (n=3; 1 killed, not shown)",
        "POfD (n=3)",
        "DDPGfD (n=3; 3 running, at 7.0e6 of 1.4e7 steps)",
        "A3C (n=3)",
    ]
    assert _legend(axes[0, 1])[0] == "LwH (n=3)" and _legend(axes[0, 1])[-1] == "A3C (n=3)"
    assert axes[0, 0].get_xlabel() == "env steps"
    plt.close(fig)


def test_fig6_eight_panels_one_curve_per_beta(store):
    ds = load(store, ["f6"])
    panels, ncols = figures.fig6(ds, make_cells(ds))
    fig, axes = plots.plot_fig6(panels, ncols)
    assert axes.shape == (2, 4)
    titles = [ax.get_title() for ax in axes.flat]
    assert titles[0] == "(a) SenAvo-Pri, σ_h = 0.2" and titles[7] == "(h) Naive-Pri, σ_h = 0.5"
    assert all(_legend(ax) == ["β = 1e-05 (n=1)", "β = 0.0001 (n=1)"] for ax in axes.flat)
    # each curve's final mean is its sigma_h (as written)
    assert panels[2].curves[0].mean[-1] == pytest.approx(0.4)
    plt.close(fig)


def test_fig7_and_fig8_layouts(store):
    ds = load(store, ["f7"])
    fig, axes = plots.plot_fig7(figures.fig7(ds, make_cells(ds)))
    assert [ax.get_title() for ax in axes.flat] == [
        "(a) SenAvo-Pri, no prior decay",
        "(b) Naive-Pri, no prior decay",
    ]
    assert _legend(axes[0, 0]) == ["σ_h = 0.2 (n=1)", "σ_h = 0.4 (n=1)"]
    plt.close(fig)
    ds = load(store, ["f8"])
    panels, ncols = figures.fig8(ds, make_cells(ds))
    fig, axes = plots.plot_fig8(panels, ncols)
    assert [ax.get_title() for ax in axes.flat] == [
        "(a) Success rate, SenAvo-Pri",
        "(b) Success rate, Naive-Pri",
        "(c) Expected return, SenAvo-Pri",
        "(d) Expected return, Naive-Pri",
    ]
    assert _legend(axes[1, 0]) == ["LwH, σ_h = 0.3 (n=1)", "LwH, σ_h = 0.4 (n=1)", "A3C (n=1)"]
    assert axes[1, 0].get_ylabel() == plots.RETURN_LABEL
    assert panels[2].curves[2].mean[-1] == pytest.approx(10 * 0.9 - 1)  # A3C's return
    plt.close(fig)


def test_curve_table_gives_each_curves_finals_peak_and_first_reach(t1):
    ds, cells = t1
    t = tables.curve_table(ds, cells, also=["eval/return"]).set_index("cell")
    lwh = t.loc["LwH, SenAvo-Pri"]
    assert (lwh["n"], lwh["n_running"], lwh["steps_reached"]) == (3, 0, BUDGET)
    assert lwh["final_mean"] == pytest.approx(0.9)
    assert (lwh["final_low"], lwh["final_high"]) == pytest.approx((0.8, 1.0))
    assert lwh["best_per_seed"] == "1.00 0.95 1.00"
    # mean curve 0, 0.5, 0.9, 0.9667, 0.9: its peak at the 4th grid point (steps snapped to 3.5e6)
    assert lwh["peak_of_mean"] == pytest.approx((0.95 + 0.95 + 1.0) / 3) and lwh["peak_step"] == 10_500_000
    # seed 2 is at exactly 0.8 at 7e6: reaching the threshold counts
    assert (lwh["first_0.8_per_seed"], lwh["reached_0.8"]) == ("7000000 7000000 7000000", "3 of 3")
    assert lwh["return_final_per_seed"] == "8.0 7.0 9.0"
    assert lwh["return_final_mean"] == pytest.approx(8.0)
    pofd = t.loc["POfD, SenAvo-Pri"]
    assert pofd["peak_of_mean"] == pytest.approx(0.7) and pofd["peak_step"] == 3_500_000
    assert (pofd["first_0.8_per_seed"], pofd["reached_0.8"]) == ("3500000 never never", "1 of 3")
    # still training: shown as far as the seeds got, the peak over the points all three reached
    ddpgfd = t.loc["DDPGfD, SenAvo-Pri"]
    assert (ddpgfd["n_running"], ddpgfd["steps_reached"]) == (3, 7_000_160)
    assert ddpgfd["final_mean"] == pytest.approx(0.1)
    assert ddpgfd["peak_of_mean"] == pytest.approx(0.1) and ddpgfd["peak_step"] == 7_000_000
    assert ddpgfd["reached_0.8"] == "0 of 3"
    # LwH SenAvo-Pri seed 2 stopped after 3.5e6 steps: the peak is over the first two points
    seed2 = _cell(cells, "lwh", "senavo").run_ids[2]
    cut = ds.subset(ds.runs["run_id"])
    cut.metrics = cut.metrics[~((cut.metrics["run_id"] == seed2) & (cut.metrics["step"] > 4e6))]
    row = tables.curve_table(cut, [_cell(make_cells(cut), "lwh", "senavo")]).iloc[0]
    assert (row["steps_reached"], row["final_per_seed"]) == (3_500_160, "0.90 0.80 0.60")
    assert row["peak_of_mean"] == pytest.approx(0.5) and row["peak_step"] == 3_500_000
    # ... and with no evaluation at all: nothing reached, no peak, the other two seeds' first steps
    cut.metrics = cut.metrics[cut.metrics["run_id"] != seed2]
    row = tables.curve_table(cut, [_cell(make_cells(cut), "lwh", "senavo")]).iloc[0]
    assert (row["n"], row["steps_reached"], row["reached_0.8"]) == (3, 0, "2 of 3")
    assert np.isnan(row["peak_of_mean"]) and row["first_0.8_per_seed"] == "7000000 7000000 never"
    # a flat curve's peak has no step
    assert np.isnan(t.loc["A3C, no prior", "peak_step"]) and t.loc["A3C, no prior", "peak_of_mean"] == 0


def test_grid_view_lays_the_curve_table_out_as_the_papers_grid(t1):
    ds, cells = t1
    grid = tables.grid_view(tables.curve_table(ds, cells), rows=("algo",), column="prior").set_index("algo")
    assert list(grid.columns) == ["Naive-Pri", "no prior", "SenAvo-Pri"]
    assert grid.loc["LwH", "SenAvo-Pri"] == "0.90 [0.80, 1.00]; reached 0.8 at 7.0 M"
    # Naive-Pri: seeds 0 and 1 at 10.5 M, seed 2 only at its last evaluation (14 M)
    assert grid.loc["LwH", "Naive-Pri"] == "0.80 [0.70, 0.90]; reached 0.8 at 10.5–14.0 M"
    assert grid.loc["POfD", "SenAvo-Pri"] == "0.50 [0.40, 0.60]; reached 0.8 at 3.5 M (1 of 3 seeds)"
    assert grid.loc["POfD", "Naive-Pri"] == "0.30 [0.20, 0.40]; never reached 0.8; seed 2 missing"
    assert grid.loc["DDPGfD", "SenAvo-Pri"] == "training (0 of 3 done)"
    assert grid.loc["A3C", "no prior"] == "0.00 [0.00, 0.00]; never reached 0.8"
    assert grid.loc["A3C", "SenAvo-Pri"] == "—"  # no such cell


def test_fig5_flights_come_from_the_logged_trajectories(t1):
    ds, cells = t1
    flights, used = figures.fig5(ds, [c for c in cells if c.config["algo"] == "lwh"])
    assert len(flights) == 4 and len(used) == 2
    assert flights[0].title.startswith("(a) Trajectory I (LwH trained with SenAvo-Pri)")
    assert flights[3].title.startswith("(d) Trajectory IV (LwH trained with Naive-Pri)")
    assert [f.title.split("episode ")[1] for f in flights] == [
        "0",
        "2",
        "3",
        "1",
    ]  # successes first, no task twice
    fig, axes = plots.plot_fig5(flights)
    assert axes.shape == (2, 4) and axes[1, 0].get_ylabel() == "speed (m/s)"
    plt.close(fig)


# -- the command line, export and report -----------------------------------------------------------------


def test_cli_all_writes_a_self_contained_report(store, tmp_path):
    out = tmp_path / "report"
    assert (
        main(["all", "--tracking-uri", store, "--experiment", "t1", "--out", str(out), "--format", "png"])
        == 0
    )
    page = (out / "index.html").read_text()
    for name in ("fig4", "fig5", "fig6", "fig8", "fig9"):
        assert f'src="{name}.png"' in page and (out / f"{name}.png").is_file()
    assert "http://" not in page and "https://" not in page and "<script" not in page
    assert "not made: fig7" in page  # t1 has no runs without prior decay
    assert "The curves in numbers" in page
    cells_md = (out / "fig4_cells.md").read_text()
    assert "| LwH, SenAvo-Pri | 3 | 0 | 14.0 M | 0.900 |" in cells_md
    assert "| 0.967 | 10.5 M | 3 of 3 | 7.0 M 7.0 M 7.0 M |" in cells_md  # steps exact to the half million
    assert len(pd.read_csv(out / "fig4_cells.csv")) == len(pd.read_csv(out / "table1.csv"))
    assert list(pd.read_csv(out / "fig6_cells.csv")["cell"]) == ["LwH, SenAvo-Pri", "LwH, Naive-Pri"]
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["table1"]["experiments"] == ["t1"] and prov["table1"]["statuses"]["RUNNING"] == 3
    assert {r["status"] for r in prov["table1"]["excluded"]} == {"FAILED", "KILLED"}
    assert any(c.startswith("c0ffee") for c in prov["fig4"]["git_commits"])
    assert prov["table1"]["machines"] == {"not recorded": prov["table1"]["runs"]}  # synthetic runs
    assert "\\begin{tabular}" in (out / "table1.tex").read_text()


def test_export_round_trip_gives_the_same_artifacts(store, tmp_path, capsys):
    path = tmp_path / "t1.zip"
    assert main(["export", "--tracking-uri", store, "--experiment", "t1", "f6", "--out", str(path)]) == 0
    with zipfile.ZipFile(path) as z:
        assert {
            "runs.csv",
            "metrics.csv",
            "params.csv",
            "tags.csv",
            "trajectories.csv",
            "provenance.json",
        } <= set(z.namelist())
    back = read_export(path, ["t1"])
    direct = load(store, ["t1"], metrics=["eval/"])
    pd.testing.assert_frame_equal(back.runs, direct.runs)
    pd.testing.assert_frame_equal(back.metrics, direct.metrics)
    a = tables.table1(back, make_cells(back)).drop(columns=["runs"])
    b = tables.table1(direct, make_cells(direct)).drop(columns=["runs"])
    pd.testing.assert_frame_equal(a, b)
    for src in (["--tracking-uri", store], ["--from", str(path)]):
        out = tmp_path / src[0].strip("-")
        assert main(["table1", "--experiment", "t1", "--out", str(out), *src]) == 0
    assert (
        main(["fig5", "--experiment", "t1", "--out", str(out), "--format", "png", "--from", str(path)]) == 0
    )
    csv = [pd.read_csv(tmp_path / d / "table1.csv") for d in ("tracking-uri", "from")]
    pd.testing.assert_frame_equal(*csv)
    capsys.readouterr()
    assert main(["fig6", "--from", str(path), "--experiment", "nope"]) == 2
    assert "f6, t1" in capsys.readouterr().err
    bare = tmp_path / "bare.zip"
    assert (
        main(
            [
                "export",
                "--tracking-uri",
                store,
                "--experiment",
                "t1",
                "--out",
                str(bare),
                "--trajectories",
                "0",
            ]
        )
        == 0
    )
    assert main(["fig5", "--from", str(bare), "--experiment", "t1", "--out", str(tmp_path / "x")]) == 1
    assert "fig5 needs the final evaluation's trajectories" in capsys.readouterr().err


def test_several_exports_read_as_one_the_newest_copy_of_a_run_wins(store, tmp_path, capsys):
    # A grid exported in parts (per experiment, per session): --from takes them all.
    t1, f6, both = (tmp_path / f"{n}.zip" for n in ("t1", "f6", "both"))
    for path, exps in ((t1, ["t1"]), (f6, ["f6"]), (both, ["t1", "f6"])):
        assert main(["export", "--tracking-uri", store, "--experiment", *exps, "--out", str(path)]) == 0
    whole = read_export(both)
    parts = read_exports([t1, f6])
    assert sorted(parts.experiments) == ["f6", "t1"]
    for name in ("runs", "params", "tags", "metrics", "trajectories"):
        a = getattr(parts, name).sort_values(list(getattr(parts, name).columns)).reset_index(drop=True)
        b = getattr(whole, name).sort_values(list(getattr(whole, name).columns)).reset_index(drop=True)
        pd.testing.assert_frame_equal(a, b, check_dtype=False)
    assert parts.source["export"] == f"{t1}, {f6}"
    # The same runs in two files: each run once, from the file exported last.
    again = read_exports([both, t1])
    assert len(again.runs) == len(whole.runs) and again.runs["run_id"].is_unique
    assert len(again.metrics) == len(whole.metrics)
    assert read_exports([t1, f6], ["f6"]).experiments == ["f6"]
    with pytest.raises(UnknownExperimentError, match="nope"):
        read_exports([t1, f6], ["nope"])
    # The CLI: a table from two files equals the one from the file holding both.
    for name, src in (("two", [str(t1), str(f6)]), ("one", [str(both)])):
        assert main(["table1", "--experiment", "t1", "--out", str(tmp_path / name), "--from", *src]) == 0
    pd.testing.assert_frame_equal(*(pd.read_csv(tmp_path / d / "table1.csv") for d in ("two", "one")))
    capsys.readouterr()
    assert main(["fig6", "--from", str(t1), str(f6), "--experiment", "nope"]) == 2
    assert "f6, t1" in capsys.readouterr().err


def test_from_before_the_artifact_still_parses(store, tmp_path):
    path = tmp_path / "t1.zip"
    assert main(["export", "--tracking-uri", store, "--experiment", "t1", "--out", str(path)]) == 0
    assert main(["--from", str(path), "table1", "--experiment", "t1", "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "table1.csv").is_file()
    with pytest.raises(SystemExit):
        main(["--from", str(path)])
