"""A second algorithm for the interface tests: a random policy with a learnable-free 'update'.

It is registered the way a real one is (a config dataclass, a factory, a yaml naming
``toy_schema``) and runs through ``run.py`` with no change to the training loop. It is
written as a single-run runner and registered through ``solo``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lwh.algos import RunContext, register_algo, solo
from lwh.algos.onpolicy import EpisodeWindow, env_base_seed
from lwh.envs.vector_env import UavNavVectorEnv


@dataclass
class ToyConfig:
    name: str = "toy"
    throttle: float = 0.5
    steps_per_iter: int = 10


class ToyRunner:
    def __init__(self, cfg: ToyConfig, ctx: RunContext):
        self.cfg, self.ctx = cfg, ctx
        self.env = UavNavVectorEnv(ctx.num_envs, preset=ctx.params, reward=ctx.reward)
        self.obs, _ = self.env.reset(seed=env_base_seed(ctx.seed))
        self.rng = np.random.default_rng(ctx.seed)
        self.window = EpisodeWindow(ctx.num_envs)
        self.steps = 0

    @property
    def global_steps(self) -> int:
        return self.steps

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([np.zeros(len(obs)), np.full(len(obs), self.cfg.throttle)], axis=1)

    def iterate(self) -> dict[str, float]:
        for _ in range(self.cfg.steps_per_iter):
            action = self._act(self.obs) + 0.1 * self.rng.standard_normal((len(self.obs), 2))
            self.obs, reward, term, trunc, info = self.env.step(action)
            self.window.add(reward, term | trunc, info["success"])
            self.steps += self.ctx.num_envs
        return {"loss/toy": float(self.steps)}

    def log_metrics(self) -> dict[str, float]:
        return self.window.drain()

    def eval_policy(self):
        return lambda obs, start: self._act(obs)

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "env": self.env.batch.state_dict(), "obs": self.obs.copy(),
                "rng": self.rng.bit_generator.state, "window": self.window.state_dict()}  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps = int(state["steps"])
        self.env.batch.load_state_dict(state["env"])
        self.obs = np.array(state["obs"], dtype=np.float32)
        self.rng.bit_generator.state = state["rng"]
        self.window.load_state_dict(state["window"])

    def datasets(self) -> list[dict[str, Any]]:
        """None: it learns from its own experience only."""
        return []

    def close(self) -> None:
        pass


def check(cfg: ToyConfig, ctx: RunContext) -> None:
    if not -1.0 <= cfg.throttle <= 1.0:
        raise ValueError(f"algo.throttle={cfg.throttle!r} must lie in [-1, 1]")


# Written for one run at a time: ``solo`` steps a population of them in lockstep.
register_algo("toy", ToyConfig(), solo(ToyRunner), check)
