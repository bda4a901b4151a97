"""The demonstrations a run learns from (DDPGfD, POfD): one set per run, from its prior at
its sigma_h on its env and seed (SPEC section 5), generated on first use and cached, and
recorded in MLflow as an input dataset with its digest."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from lwh.runs.context import RunContext
from lwh.runs.demos import DemoSpec, ensure

log = logging.getLogger(__name__)


def demo_spec(ctx: RunContext, transitions: int) -> DemoSpec:
    """The demonstration set of a run: its prior, sigma_h, env and seed."""
    return DemoSpec(
        prior=ctx.prior,
        sigma_h=ctx.sigma_h,
        sigma_is_variance=ctx.sigma_is_variance,
        naive_legs=ctx.naive_legs,
        env_preset=ctx.env_preset,
        env_overrides=ctx.env_overrides,
        reward=ctx.reward,
        seed=ctx.seed,
        transitions=transitions,
    )


@dataclass
class RunDemos:
    """One run's demonstrations and where they came from."""

    spec: DemoSpec
    arrays: dict[str, np.ndarray]
    digest: str
    path: str
    summary: dict[str, Any]

    def dataset(self) -> dict[str, Any]:
        """The record the training loop logs (``Tracker.log_dataset``)."""
        keys = ("transitions", "episodes_ended", "success_rate_of_ended")
        profile = {key: self.summary[key] for key in keys}
        return {
            "name": f"demos-{self.spec.prior}-{self.spec.env_preset}-s{self.spec.seed}",
            "digest": self.digest[:36],
            "source": self.path,
            "profile": {**profile, "spec": self.spec.as_dict()},
            "context": "demonstrations",
        }


def load_run_demos(ctxs: list[RunContext], transitions: int) -> list[RunDemos]:
    """Each run's demonstrations, from the cache or generated now (logged either way)."""
    out = []
    for ctx in ctxs:
        spec = demo_spec(ctx, transitions)
        t0 = time.perf_counter()
        demos, path = ensure(spec, log=log)
        seconds = time.perf_counter() - t0
        log.info("demonstrations of %s (seed %d): %s, %.1f s", ctx.prior, ctx.seed, path, seconds)
        out.append(RunDemos(spec, demos.arrays, demos.digest, str(path), demos.summary()))
    return out


def check_digest(saved: str, demos: RunDemos | None) -> None:
    """Refuse a checkpoint trained on other demonstrations than the run has now."""
    mine = demos.digest if demos is not None else ""
    if saved != mine:
        raise ValueError(
            f"the checkpoint was trained on demonstrations {saved[:12] or '(none)'}, "
            f"this run has {mine[:12] or '(none)'}"
        )
