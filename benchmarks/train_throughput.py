"""End-to-end training throughput (env steps/s) of both runners at J = 16, one process.

    python benchmarks/train_throughput.py [--seconds 30] [--runners sync async] [--minibatches 4 16]

Measures collection, acting and updates (no evaluation, no tracking) of LwH with the
SenAvo prior on ``env=paper``, after a short warm-up.
"""

from __future__ import annotations

import argparse
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

from lwh.algos.lwh import LwHConfig  # noqa: E402
from lwh.envs import make_params  # noqa: E402


def measure(runner_name: str, minibatches: int, seconds: float, num_envs: int) -> float:
    """Env steps per second over about ``seconds`` after warm-up."""
    cfg = LwHConfig(minibatches=minibatches)
    params = make_params("paper")
    if runner_name == "async":
        from lwh.algos.async_runner import AsyncRunner

        runner = AsyncRunner(cfg, params, "sparse", "senavo", num_envs, 0)
    else:
        from lwh.algos.sync_runner import SyncRunner

        runner = SyncRunner(cfg, params, "sparse", "senavo", num_envs, 0)
    try:
        warm = time.perf_counter()
        while time.perf_counter() - warm < (20.0 if runner_name == "async" else 2.0):
            runner.iterate()
        t0, s0 = time.perf_counter(), runner.global_steps
        while time.perf_counter() - t0 < seconds:
            runner.iterate()
        return (runner.global_steps - s0) / (time.perf_counter() - t0)
    finally:
        if hasattr(runner, "close"):
            runner.close()


def main() -> None:
    """Print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--runners", nargs="+", default=["sync", "async"])
    parser.add_argument("--minibatches", type=int, nargs="+", default=[4, 16, 1])
    parser.add_argument("--num-envs", type=int, default=16)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{os.cpu_count()} cores, torch {torch.__version__}, J = {args.num_envs}, env=paper, LwH + SenAvo")
    print("| runner | optimizer steps per J x t_max samples | env steps/s |")
    print("|---|---:|---:|")
    for name in args.runners:
        for mb in args.minibatches if name == "sync" else [args.num_envs]:
            fps = measure(name, mb, args.seconds, args.num_envs)
            print(f"| {name} | {mb} | {fps:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
