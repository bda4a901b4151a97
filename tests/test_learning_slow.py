"""Learning checks (slow: minutes). Run with ``pytest -m slow``."""

from __future__ import annotations

import pytest
from budget import budget
from train_helpers import make_cfg

from lwh.train import train


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 3e6 steps: 3 min on an AMD EPYC family 25 core, 11 on a family 23
def test_lwh_with_senavo_learns_to_navigate(tmp_path):
    """Measured in the 1.4e7-step run of seed 0 with SenAvo-Pri (docs/results.md): 0.81 at 2e6
    steps, 1.00 at 3e6."""
    cfg = make_cfg(*budget(steps=3_000_000, eval_every=1_000_000), "tracking=none")
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert result["eval/success_rate"] >= 0.5
