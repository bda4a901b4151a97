"""What the training tests share: the Hydra config composed with overrides, the tiny budget,
a population's members and jobs, and random learner batches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from budget import tiny
from hydra import compose, initialize_config_dir

from lwh.algos.lwh import Batch
from lwh.checkpoint import read_checkpoint
from lwh.config import register_configs
from lwh.train import Job, train

CONF = str(Path(__file__).resolve().parents[1] / "conf")
#: The training tests' budget (test_train, test_checkpoint, test_population, test_gym_task).
TINY = tiny(steps=3200, checkpoint_every=1600, eval_every=1600, episodes=4, trajectories=2, max_steps=60)
#: Three members that differ in everything a member may differ in: (seed, sigma_h, beta).
MEMBERS = [(0, 0.4, 5e-5), (1, 0.3, 1e-4), (2, 0.5, 0.0)]

register_configs()


def make_cfg(*overrides: str):
    """``conf/config.yaml`` composed with ``overrides``, as ``run.py`` composes it."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("config", overrides=list(overrides))


def member_jobs(tmp_path: Path, *extra: str, members=MEMBERS, prefix: str = "m") -> list[Job]:
    """One job a member, at :data:`TINY` with ``extra`` overrides, in ``tmp_path/<prefix><seed>``."""
    return [
        Job(
            make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}", *extra),
            tmp_path / f"{prefix}{s}",
            [f"seed={s}"],
        )
        for s, h, b in members
    ]


def assert_equal_to_runs_alone(tmp_path: Path, members: list[tuple]) -> None:
    """Each of ``members`` (seed, sigma_h, beta), trained in ``tmp_path/m<seed>``, ends with
    the weights of the same run trained alone (in ``tmp_path/alone<seed>``)."""
    for s, h, b in members:
        train(
            make_cfg(*TINY, f"seed={s}", f"sigma_h={h}", f"beta={b}", "tracking=none"), tmp_path / f"alone{s}"
        )
        pop = read_checkpoint(tmp_path / f"m{s}/checkpoints/last.pt")["runner"]["net"]["flat"]
        alone = read_checkpoint(tmp_path / f"alone{s}/checkpoints/last.pt")["runner"]["net"]["flat"]
        np.testing.assert_array_equal(pop, alone)


def random_batch(rng: np.random.Generator, B: int, with_prior: bool = True, K: int = 1) -> Batch:
    """A random batch of K members' B samples each, (K, B, ...)."""
    f32 = np.float32
    return Batch(
        obs=(rng.standard_normal((K, B, 22)) * 2).astype(f32),
        actions=rng.standard_normal((K, B, 2)).astype(f32),
        prior_mu=(rng.random((K, B, 2)) - 0.5).astype(f32) if with_prior else None,
        prior_var=rng.uniform(0.05, 0.5, (K, B, 2)).astype(f32) if with_prior else None,
        advantages=rng.standard_normal((K, B)).astype(f32),
        returns=rng.standard_normal((K, B)).astype(f32),
    )
