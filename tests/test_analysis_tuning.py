"""``python -m analysis tuning`` rebuilds a published study's table and plots from its export
and its study database (docs/results/tune_pofd_2m)."""

from __future__ import annotations

from pathlib import Path

from analysis.cli import main

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = ROOT / "docs" / "results" / "tune_pofd_2m"


def test_the_published_study_is_rebuilt_from_its_export_and_database(tmp_path):
    code = main(
        ["tuning", "--from", str(PUBLISHED / "runs.zip"), "--storage", f"sqlite:///{PUBLISHED / 'optuna.db'}",
         "--out", str(tmp_path), "--format", "png"]
    )  # fmt: skip
    assert code == 0
    assert (tmp_path / "tuning.md").read_text() == (PUBLISHED / "tuning.md").read_text()
    assert (tmp_path / "tune_pofd-61331d55a5c8_history.png").stat().st_size > 10_000
    assert (tmp_path / "tune_pofd-61331d55a5c8_importances.png").stat().st_size > 10_000


def test_no_study_in_the_data_is_a_clear_error(tmp_path, capsys):
    table1 = ROOT / "docs" / "results" / "table1.zip"
    assert main(["tuning", "--from", str(table1), "--experiment", "table1", "--out", str(tmp_path)]) == 1
    assert "no Optuna study in table1" in capsys.readouterr().err


def test_the_best_settings_are_written_as_the_overrides_that_retrain_them():
    from analysis.tuning import best_overrides

    params = {"algo.lambda_1": 0.0056279320474151686, "algo.n_step": 5, "algo.kind": "x"}
    assert best_overrides(params) == "algo.lambda_1=0.0056279320474151686 algo.n_step=5 algo.kind=x"
    published = (PUBLISHED / "tuning.md").read_text()
    line = "algo.lambda_1=0.0056279320474151686 algo.disc_lr=0.0006074996073425694"
    assert f"- tune_pofd-61331d55a5c8: `{line}`" in published


def test_a_study_parent_run_is_left_out_of_the_per_run_tables(tmp_path):
    """The study's parent run (no algorithm, no seed) is no cell of Table I; each complete
    trial's settings are a column of their own."""
    code = main(
        ["table1", "--from", str(PUBLISHED / "runs.zip"), "--experiment", "tune_pofd", "--out", str(tmp_path)]
    )
    assert code == 0
    header = (tmp_path / "table1.md").read_text().split("\n| prior |")[1].split("\n")[0]
    assert header.count("POfD, algo.disc_lr=") == 2 * 8  # 8 trials, each beside its paper column


def test_a_study_whose_trials_all_tied_names_no_best_to_retrain(tmp_path):
    """The published DDPGfD study at 1.5e6 steps a trial: all 6 scored 0, so there is no
    best trial and no overrides to retrain."""
    published = ROOT / "docs" / "results" / "tune_ddpgfd_1m5"
    code = main(
        ["tuning", "--from", str(published / "runs.zip"), "--storage", f"sqlite:///{published / 'optuna.db'}",
         "--out", str(tmp_path), "--format", "png"]
    )  # fmt: skip
    assert code == 0
    text = (tmp_path / "tuning.md").read_text()
    assert text == (published / "tuning.md").read_text()
    assert "| 6 | 0 | 0 | - | - | - |" in text
    assert "none: its 6 complete trials all scored 0.000" in text
    assert not (tmp_path / "tune_ddpgfd-c5ff872ea539_importances.png").exists()
