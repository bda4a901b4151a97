"""Sweep grids (lwh.sweep): presets' sub-grids, narrowed or changed by the command line."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from hydra_plugins.lwh_grid_sweeper.grid_sweeper import hydra_parser, job_overrides, sweep_cells
from lwh.config import flatten, register_configs
from lwh.identity import run_key
from lwh.sweep import GridError, expand, preset_grid, variant

register_configs()

ROOT = Path(__file__).resolve().parent.parent
PARSE = hydra_parser()
TABLE1 = [
    {"algo": "lwh,pofd,ddpgfd", "prior": "senavo,naive", "seed": "0,1,2"},
    {"algo": "a3c", "seed": "0,1,2"},
]


def labels(cells):
    return [c.label for c in cells]


def test_table1_is_the_union_of_its_subgrids_a3c_once_per_seed():
    cells = expand(TABLE1, None, [], PARSE)
    assert len(cells) == 3 * 2 * 3 + 3
    assert labels(cells)[:2] == ["algo=lwh prior=senavo seed=0", "algo=lwh prior=senavo seed=1"]
    assert labels(cells)[-3:] == ["algo=a3c seed=0", "algo=a3c seed=1", "algo=a3c seed=2"]


def test_an_axis_narrows_where_it_is_and_leaves_other_subgrids_alone():
    cells = expand(TABLE1, None, ["seed=0", "prior=naive"], PARSE)
    assert labels(cells) == [
        "algo=lwh prior=naive seed=0",
        "algo=pofd prior=naive seed=0",
        "algo=ddpgfd prior=naive seed=0",
        "algo=a3c seed=0",  # no prior axis: A3C stays
    ]


def test_narrowing_to_values_off_a_subgrid_drops_it():
    assert labels(expand(TABLE1, None, ["algo=lwh", "seed=1"], PARSE)) == [
        "algo=lwh prior=senavo seed=1",
        "algo=lwh prior=naive seed=1",
    ]
    assert labels(expand(TABLE1, None, ["algo=a3c,pofd", "prior=senavo", "seed=2"], PARSE)) == [
        "algo=pofd prior=senavo seed=2",
        "algo=a3c seed=2",
    ]


def test_values_off_the_whole_grid_change_the_axis():
    assert labels(expand([{"prior": "senavo,naive", "seed": "0,1,2"}], None, ["seed=5,6"], PARSE)) == [
        "prior=senavo seed=5",
        "prior=senavo seed=6",
        "prior=naive seed=5",
        "prior=naive seed=6",
    ]


def test_numbers_compare_by_value_and_fixed_overrides_go_to_every_cell():
    cells = expand([{"sigma_h": "0.2,0.3,0.4,0.5", "seed": "0,1"}], None, ["sigma_h=0.40", "beta=0"], PARSE)
    assert labels(cells) == ["sigma_h=0.4 seed=0", "sigma_h=0.4 seed=1"]
    assert cells[0].overrides == ["beta=0", "sigma_h=0.4", "seed=0"]


def test_a_command_line_list_off_the_grid_adds_an_axis_and_params_add_to_every_subgrid():
    cells = expand([{"prior": "senavo"}, {"algo": "a3c"}], {"seed": "0,1"}, ["beta=0,1e-5"], PARSE)
    assert labels(cells) == [
        "seed=0 prior=senavo beta=0",
        "seed=0 prior=senavo beta=1e-05",
        "seed=1 prior=senavo beta=0",
        "seed=1 prior=senavo beta=1e-05",
        "seed=0 algo=a3c beta=0",
        "seed=0 algo=a3c beta=1e-05",
        "seed=1 algo=a3c beta=0",
        "seed=1 algo=a3c beta=1e-05",
    ]


def test_no_grid_is_hydras_cartesian_product_and_duplicates_go():
    assert labels(expand([], None, ["seed=0,1", "sigma_h=0.2,0.3"], PARSE)) == [
        "seed=0 sigma_h=0.2",
        "seed=0 sigma_h=0.3",
        "seed=1 sigma_h=0.2",
        "seed=1 sigma_h=0.3",
    ]
    assert labels(expand([{"seed": "0,1"}, {"seed": "1,2"}], None, [], PARSE)) == [
        "seed=0",
        "seed=1",
        "seed=2",
    ]


def test_two_presets_grids_or_a_sweep_over_presets_are_refused():
    with pytest.raises(GridError, match="presets fig6, fig7 each carry a grid"):
        preset_grid({"fig7": [{"seed": "0"}], "fig6": [{"seed": "0"}]})
    with pytest.raises(GridError, match=r"\+experiment=fig6,fig7 sweeps over presets"):
        expand([], None, ["+experiment=fig6,fig7"], PARSE)
    with pytest.raises(GridError, match="non-empty list"):
        preset_grid({"x": []})


def test_the_variant_keeps_what_changes_results():
    fixed = ["+experiment=fig7", "tracking.tracking_uri=sqlite:///x.db", "train.total_steps=2000"]
    fixed.append("eval.episodes=3")
    assert variant(fixed) == "eval.episodes=3 train.total_steps=2000"
    assert variant(["hydra.launcher.processes=1", "sweep.name=x"]) == ""


def compose_cfg(overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=True)


def test_run_key_ignores_tracking_sweep_and_resume_only():
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        a = flatten(compose("config", overrides=["seed=1"]))
    same = dict(a, **{"tracking.experiment": "other", "sweep.cell": "seed=1", "train.resume_from": "/x"})
    assert run_key(same) == run_key(a)
    assert run_key(dict(a, seed=2)) != run_key(a)
    assert run_key(dict(a, **{"train.total_steps": 2000})) != run_key(a)
    assert len(run_key(a)) == 16


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        # Keys the runs of this project's store carry (Table I, Fig. 7): settings added since
        # must leave them alone (lwh.identity.neutral_values), or re-run sweeps retrain everything.
        (["+experiment=table1", "algo=lwh", "prior=senavo", "seed=0"], "7caadacc2418ae3b"),
        (["+experiment=table1", "algo=pofd", "prior=naive", "seed=1"], "4865a34b22979c3b"),
        (["+experiment=table1", "algo=a3c", "prior=none", "seed=2"], "ea598cf33bf6c0fd"),
        (["+experiment=table1", "algo=ddpgfd", "prior=naive", "seed=0"], "017e1a728b7be4b2"),
        (["+experiment=fig7", "prior=senavo", "sigma_h=0.2", "seed=0"], "e42ca98751ede167"),
    ],
)
def test_run_keys_of_trained_runs_stay_the_same(overrides, key):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        flat = flatten(compose("config", overrides=overrides))
    assert run_key(flat) == key
    if "algo.policy_loss" in flat:
        assert flat["algo.policy_loss"] == "a2c"
        assert run_key(dict(flat, **{"algo.policy_loss": "ppo"})) != key
        assert run_key(dict(flat, **{"algo.ppo_epochs": 8})) != key
        assert flat["algo.reward_scale"] == 1.0
        assert run_key(dict(flat, **{"algo.reward_scale": 0.01})) != key


@pytest.mark.parametrize(
    ("preset", "n", "first", "last"),
    [
        ("table1", 21, "algo=lwh prior=senavo seed=0", "algo=a3c seed=2"),
        (
            "fig6",
            96,
            "prior=senavo sigma_h=0.2 beta=5e-06 seed=0",
            "prior=naive sigma_h=0.5 beta=0.0001 seed=2",
        ),
        ("fig7", 24, "prior=senavo sigma_h=0.2 seed=0", "prior=naive sigma_h=0.5 seed=2"),
        ("fig8", 27, "algo=lwh prior=senavo sigma_h=0.2 seed=0", "algo=a3c seed=2"),
        ("smoke", 6, "algo=lwh prior=senavo seed=0", "algo=ddpg algo.learning_starts=500 seed=0"),
    ],
)
def test_each_preset_carries_its_whole_grid(monkeypatch, preset, n, first, last):
    monkeypatch.setenv("LWH_EXPERIMENTS", str(ROOT / "experiments"))
    cfg = compose_cfg([f"+experiment={preset}"])
    name, cells = sweep_cells(cfg, [f"+experiment={preset}"])
    assert (name, len(cells), cells[0].label, cells[-1].label) == (preset, n, first, last)
    jobs = job_overrides(name, cells, [f"+experiment={preset}", "hydra.launcher.processes=1"])
    assert jobs[0][0] == f"+experiment={preset}"
    assert f"sweep.name='{preset}'" in jobs[0]
    assert f"""sweep.args='["+experiment={preset}"]'""" in jobs[0]
    # Jobs compose (sub-grid keys such as algo.learning_starts exist for their algorithm): one
    # per algorithm, and the last.
    firsts = {dict(c.axes).get("algo", ""): j for c, j in reversed(list(zip(cells, jobs, strict=True)))}
    for job in [*firsts.values(), jobs[-1]]:
        compose_cfg(job)


def test_combining_two_gridded_presets_fails_clearly(monkeypatch):
    monkeypatch.setenv("LWH_EXPERIMENTS", str(ROOT / "experiments"))
    cfg = compose_cfg(["+experiment=[fig6,fig7]"])
    with pytest.raises(GridError, match="presets fig6, fig7 each carry a grid"):
        sweep_cells(cfg, ["+experiment=[fig6,fig7]"])


@pytest.mark.e2e  # run.py -m as a subprocess; fast: the sweep_cells refusals above
def test_run_py_refuses_a_bad_sweep_before_any_job(tmp_path):
    import subprocess
    import sys

    args = [sys.executable, str(ROOT / "run.py"), "-m", "+experiment=[fig6,fig7]"]
    out = subprocess.run(
        [*args, f"hydra.sweep.dir={tmp_path}"], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert "error: presets fig6, fig7 each carry a grid" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "mlflow.db").exists(), "nothing is written"


def test_a_list_partly_off_the_grid_is_refused():
    with pytest.raises(GridError, match=r"seed=0,5: 5 is on no sub-grid of the preset"):
        expand(TABLE1, None, ["seed=0,5"], PARSE)


@pytest.mark.parametrize(
    "text", ["a b", "it's", 'say "hi"', "x\\ y", "C:\\dir\\", '["tracking.experiment=\\"v 2\\""]']
)
def test_sweep_records_survive_hydras_quoting(text):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from hydra_plugins.lwh_grid_sweeper.grid_sweeper import quoted

    assert OverridesParser.create().parse_override(f"sweep.variant={quoted(text)}").value() == text


def test_a_checkpoint_written_before_a_neutral_setting_existed_resumes():
    from lwh.config import ConfigError
    from lwh.identity import check_resumable as _check_resumable

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        now = flatten(compose("config", overrides=["algo=pofd", "prior=naive"]))
    saved = {k: v for k, v in now.items() if not k.startswith("algo.ppo") and k != "algo.policy_loss"}
    _check_resumable(saved, now)  # the new settings at their neutral values: the same run
    with pytest.raises(ConfigError, match=r"algo.policy_loss: 'a2c' -> 'ppo'"):
        _check_resumable(saved, dict(now, **{"algo.policy_loss": "ppo"}))
