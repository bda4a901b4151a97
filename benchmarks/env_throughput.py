"""Env steps per second of the batched simulator, one process, on each engine.

    python benchmarks/env_throughput.py [--seconds 3] [--sizes 1 16 256 4096]
    python benchmarks/env_throughput.py --engines numpy torch:cpu torch:cuda --sizes 1536 16384

For each engine and N: random actions, and the SenAvo prior choosing the actions (prior
mean plus Gaussian noise, sigma_h = 0.4, as when collecting demonstrations), the actions
made on the engine's device. Prints a markdown table; rows of one invocation compare.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from typing import Any

import numpy as np

from lwh.engine import Engine, resolve_engine
from lwh.envs import UavNavVectorEnv
from lwh.priors import make_prior


def _noise(engine: Engine, num_envs: int, seed: int) -> Any:
    """A function giving (num_envs, 2) standard normals on the engine's device."""
    if engine.is_numpy:
        rng = np.random.default_rng(seed)
        return lambda: rng.standard_normal((num_envs, 2))
    import torch

    gen = torch.Generator(device=engine.device).manual_seed(seed)
    return lambda: torch.randn((num_envs, 2), generator=gen, dtype=torch.float64, device=engine.device)


def _sync(engine: Engine) -> None:
    if engine.device.startswith("cuda"):
        import torch

        torch.cuda.synchronize(engine.device)


def measure(
    num_envs: int, with_prior: bool, seconds: float, preset: str, engine: Engine
) -> tuple[float, float]:
    """Env-steps/s over about ``seconds`` of stepping, and the episodes finished per second."""
    env = UavNavVectorEnv(num_envs, preset=preset, engine=engine)
    obs, _ = env.reset(seed=0)
    noise = _noise(engine, num_envs, 1)
    prior = make_prior("senavo", env.params, 0.4) if with_prior else None
    start = engine.asarray(np.ones(num_envs, dtype=bool))

    def act(obs: Any, start: Any) -> Any:
        if prior is None:
            return engine.xp.clip(0.5 * noise(), -1.0, 1.0)
        mean, std = prior(obs, start)
        return mean + std * noise()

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
    _sync(engine)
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
    parser.add_argument(
        "--engines", nargs="+", default=["numpy"], help="numpy, torch:cpu, torch:cuda, torch:cuda:N"
    )
    args = parser.parse_args()
    engines = [resolve_engine(*e.split(":", 1)) if ":" in e else resolve_engine(e) for e in args.engines]
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, numpy {np.__version__}, preset {args.preset}")
    for engine in engines:
        if engine.device.startswith("cuda"):
            import torch

            print(f"{engine.device}: {torch.cuda.get_device_name(engine.device)}")
    print("| engine | num_envs | random actions (steps/s) | resets/s | SenAvo prior (steps/s) | resets/s |")
    print("|---|---:|---:|---:|---:|---:|")
    for engine in engines:
        label = engine.name if engine.is_numpy else f"torch {engine.device}"
        for n in args.sizes:
            rnd, rnd_eps = measure(n, False, args.seconds, args.preset, engine)
            pri, pri_eps = measure(n, True, args.seconds, args.preset, engine)
            print(
                f"| {label} | {n} | {rnd:,.0f} | {rnd_eps:,.0f} | {pri:,.0f} | {pri_eps:,.0f} |", flush=True
            )


if __name__ == "__main__":
    main()
