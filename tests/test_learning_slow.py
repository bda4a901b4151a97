"""Learning checks (slow: minutes). Run with ``pytest -m slow``."""

from __future__ import annotations

import pytest
from test_train import make_cfg

from lwh.train import train


@pytest.mark.slow
def test_lwh_with_senavo_learns_to_navigate(tmp_path):
    """Measured: LwH + SenAvo-Pri passes 0.8 eval success by 3e6 steps (docs/results.md)."""
    cfg = make_cfg("train.total_steps=3000000", "eval.every=1000000", "tracking=none")
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert result["eval/success_rate"] >= 0.5


@pytest.mark.slow
def test_a3c_learns_on_the_dense_reward(tmp_path):
    """A3C is no strawman: with the dense reward it leaves the 0.0 floor of the sparse task."""
    cfg = make_cfg(
        "algo=a3c", "reward=dense", "train.total_steps=3000000", "eval.every=1000000", "tracking=none"
    )
    result = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    assert result["eval/success_rate"] > 0.05
