"""Env steps per second of the batched simulator, one process.

    python benchmarks/env_throughput.py [--seconds 3] [--sizes 1 16 256 4096]

For each N: random actions, and the SenAvo prior choosing the actions (prior mean plus
Gaussian noise, sigma_h = 0.4, as when collecting demonstrations). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from lwh.envs import UavNavVectorEnv
from lwh.priors import make_prior


def measure(num_envs: int, with_prior: bool, seconds: float, preset: str) -> tuple[float, float]:
    """Env-steps/s over about ``seconds`` of stepping, and the episodes finished per second."""
    env = UavNavVectorEnv(num_envs, preset=preset)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    prior = make_prior("senavo", env.params, 0.4) if with_prior else None
    start = np.ones(num_envs, dtype=bool)

    def act(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        if prior is None:
            return rng.uniform(-1.0, 1.0, size=(num_envs, 2))
        mean, std = prior(obs, start)
        return mean + std * rng.standard_normal(mean.shape)

    for _ in range(5):  # warm-up
        obs, _, term, trunc, _ = env.step(act(obs, start))
        start = term | trunc
    steps, episodes = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(10):
            obs, _, term, trunc, _ = env.step(act(obs, start))
            start = term | trunc
            episodes += int(start.sum())
        steps += 10 * num_envs
    elapsed = time.perf_counter() - t0
    return steps / elapsed, episodes / elapsed


def cpu_model() -> str:
    """The processor's model name (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    """Print the throughput table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 4096])
    parser.add_argument("--preset", default="paper")
    args = parser.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, numpy {np.__version__}, preset {args.preset}")
    print("| num_envs | random actions (steps/s) | resets/s | SenAvo prior (steps/s) | resets/s |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        rnd, rnd_eps = measure(n, False, args.seconds, args.preset)
        pri, pri_eps = measure(n, True, args.seconds, args.preset)
        print(f"| {n} | {rnd:,.0f} | {rnd_eps:,.0f} | {pri:,.0f} | {pri_eps:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
