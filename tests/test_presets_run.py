"""Every preset runs end to end at a tiny budget through `run.py -m +experiment=...`, each
narrowed to one cell per sub-grid (smoke: whole), into its own MLflow experiment."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from budget import TINY
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]

#: Long end-to-end checks (every preset's sweep through run.py -m);
#: in process: test_train's test_every_experiment_preset_composes_and_runs_tiny.
pytestmark = pytest.mark.e2e


@pytest.mark.parametrize(
    ("preset", "narrow", "cells"),
    [
        # POfD's and DDPGfD's cells compose in test_sweep_grid and run in smoke (their 1e6
        # demonstrations would cost minutes here).
        ("table1", ["seed=0", "prior=senavo", "algo=lwh,a3c"],
         {"algo=lwh prior=senavo seed=0", "algo=a3c seed=0"}),
        ("fig6", ["seed=1", "prior=naive", "sigma_h=0.3", "beta=1e-5"],
         {"prior=naive sigma_h=0.3 beta=1e-05 seed=1"}),
        ("fig7", ["seed=0", "prior=senavo", "sigma_h=0.5"], {"prior=senavo sigma_h=0.5 seed=0"}),
        ("fig8", ["seed=0", "prior=naive", "sigma_h=0.2"],
         {"algo=lwh prior=naive sigma_h=0.2 seed=0", "algo=a3c seed=0"}),
        (
            "smoke",
            [],
            {"algo=lwh prior=senavo seed=0", "algo=lwh prior=naive seed=0", "algo=a3c seed=0",
             "algo=pofd prior=senavo algo.demo_transitions=4000 seed=0",
             "algo=ddpgfd prior=senavo algo.demo_transitions=4000 algo.learning_starts=500 seed=0",
             "algo=ddpg algo.learning_starts=500 seed=0"},
        ),
    ],
)  # fmt: skip
def test_each_preset_runs_end_to_end(tmp_path, preset, narrow, cells):
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    budget = [] if preset == "smoke" else TINY  # smoke carries its own tiny budget
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", f"+experiment={preset}", *narrow, *budget,
         f"hydra.sweep.dir={tmp_path / 'm'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900, env=env,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-4000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name(preset)
    assert exp is not None, "each preset writes to its own MLflow experiment"
    found = client.search_runs([exp.experiment_id])
    assert {r.data.tags["lwh.cell"] for r in found} == cells
    assert {r.info.status for r in found} == {"FINISHED"}
    assert {r.data.tags["lwh.sweep"] for r in found} == {preset}
    if preset == "fig8":
        assert {r.data.params["reward"] for r in found} == {"dense"}
    if preset == "fig7":
        assert {r.data.params["beta"] for r in found} == {"0.0"}
