"""Populations on an accelerator, and the same rows on numpy, in one invocation: every
figure of the engine benchmark from one command.

    python benchmarks/gpu_population.py                  # a GPU machine: numpy and torch:cuda
    python benchmarks/gpu_population.py --engines numpy torch:cpu --members 1,8,32 \\
        --steps 60000 --sim-envs 1536                    # the CPU side by side

Sections:

1. the simulator alone: env steps/s at ``--sim-envs`` (random actions; what
   ``benchmarks/env_throughput.py`` measures), per engine;
2. population training: for each engine, each learner of ``--learners`` (the hand-derived
   one and the autograd one, compiled: CUDA graphs on a GPU) and each K of ``--members``, a real ``run.py -m``
   multirun of K seeds of LwH + Naive-Pri as one population in one process (evaluation at
   half the budget and at the end, 100 tasks each; MLflow into a temporary sqlite store),
   ``--steps`` env steps per member; the figure is all members' steps over the training
   loop's wall time (``result.json``), with evaluation's and tracking's shares, the peak
   host memory, the device's peak memory (CUDA) and the estimate per member that the
   launcher checks populations against (``lwh.engine.memory``);
3. projections from the largest population measured on each engine: Fig. 6's grid
   (96 runs x 14e6 steps = 1.344e9 env steps) and Table I's LwH and A3C rows (9 runs).

A row whose projected time (from the engine's previous row) would pass ``--budget-s`` is
skipped and said so; the default budget keeps the whole command under 8 minutes.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from env_throughput import cpu_model, measure  # noqa: E402
from train_throughput import _wait_rss  # noqa: E402

from lwh.engine import Engine, cuda_devices, resolve_engine  # noqa: E402

FIG6_STEPS = 96 * 14_000_000
TABLE1_STEPS = 9 * 14_000_000


def parse_engine(text: str) -> Engine:
    """``numpy``, ``torch:cpu``, ``torch:cuda``, ``torch:cuda:N``."""
    name, _, device = text.partition(":")
    return resolve_engine(name, device or ("cpu" if name == "numpy" else "auto"))


def label(engine: Engine) -> str:
    """How a row names its engine."""
    return "numpy" if engine.is_numpy else f"torch {engine.device}"


def population(engine: Engine, members: int, steps: int, work: Path, learner: str = "handwritten") -> dict:
    """One multirun of ``members`` seeds as one population on ``learner``; its figures."""
    name = f"{engine.name}-{engine.device.replace(':', '')}-k{members}-{learner}"
    sweep = work / name
    args = [
        sys.executable, str(ROOT / "run.py"), "-m", "algo=lwh", "prior=naive",
        f"seed={','.join(str(k) for k in range(members))}",
        f"engine={engine.name}", f"engine.device={engine.device}",
        f"train.total_steps={steps}", f"eval.every={max(steps // 2, 1)}", "eval.trajectories=0",
        "hydra.launcher.processes=1", f"hydra.launcher.max_members={members}",
        f"hydra.sweep.dir={sweep}", f"tracking.tracking_uri=sqlite:///{work / 'mlflow.db'}",
        f"tracking.experiment={name}", f"algo.learner={learner}",
    ]  # fmt: skip
    t0 = time.perf_counter()
    with open(work / f"{name}.log", "w") as log:
        proc = subprocess.Popen(args, cwd=work, stdout=log, stderr=subprocess.STDOUT)
        code, rss = _wait_rss(proc)
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"{name} failed:\n{(work / f'{name}.log').read_text()[-3000:]}")
    results = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/result.json"))]
    loop = max(r["wall_s"] for r in results)
    return {
        "rate": sum(r["steps"] for r in results) / loop,
        "loop_s": loop,
        "command_s": wall,
        "eval": sum(r["eval_s"] for r in results) / members / loop,
        "tracking": sum(r["tracking_s"] for r in results) / members / loop,
        "rss_mib": rss,
        "device_mib": results[0].get("device_peak_mib"),
        "success": float(np.mean([r["eval/success_rate"] for r in results])),
    }


def estimate_mib() -> float:
    """The launcher's estimate of one member's device memory (LwH, J = 16, the paper's preset)."""
    from hydra import compose, initialize_config_dir

    from lwh.algos import ALGOS
    from lwh.config import register_configs, validate

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        s = validate(compose("config", overrides=["algo=lwh", "prior=naive"]))
    return ALGOS["lwh"].member_bytes(s.algo, s.context) / 2**20


def main() -> None:
    """Print the three sections."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    gpu = bool(cuda_devices())
    parser.add_argument(
        "--engines", nargs="+", default=["numpy", "torch:cuda"] if gpu else ["numpy", "torch:cpu"]
    )
    parser.add_argument("--members", default="1,16,96,256" if gpu else "1,8,32", help="population sizes K")
    parser.add_argument("--steps", type=int, default=200_000 if gpu else 60_000, help="env steps per member")
    parser.add_argument("--sim-envs", default="1536,16384")
    parser.add_argument("--sim-seconds", type=float, default=3.0)
    parser.add_argument(
        "--learners", default="handwritten,autograd", help="algo.learner values, each a row per K"
    )
    parser.add_argument("--budget-s", type=float, default=360.0, help="training rows' time, all engines")
    args = parser.parse_args()
    engines = [parse_engine(e) for e in args.engines]
    sizes = [int(k) for k in args.members.split(",") if k]
    import torch

    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores; torch {torch.__version__}, numpy {np.__version__}"
    )
    for engine in engines:
        if engine.device.startswith("cuda"):
            total = torch.cuda.mem_get_info(engine.device)[1]
            print(f"{engine.device}: {torch.cuda.get_device_name(engine.device)}, {total / 2**30:.0f} GiB")

    print("\n1. The simulator alone (random actions), env steps/s:\n")
    sim_sizes = [int(n) for n in args.sim_envs.split(",") if n]
    print("| engine | " + " | ".join(f"{n:,} envs" for n in sim_sizes) + " |")
    print("|---|" + "---:|" * len(sim_sizes))
    for engine in engines:
        rates = [measure(n, False, args.sim_seconds, "paper", engine)[0] for n in sim_sizes]
        print(f"| {label(engine)} | " + " | ".join(f"{r:,.0f}" for r in rates) + " |", flush=True)

    per_member = estimate_mib()
    print(
        f"\n2. Population training: LwH + Naive-Pri, J = 16, A3C's optimizer-step count, "
        f"{args.steps:,} env steps per member, evaluation (100 tasks) at half and at the end, "
        f"MLflow (sqlite). Estimated device memory per member: {per_member:.1f} MiB.\n"
    )
    print(
        "| engine | learner | K | env steps/s (all members) | loop | eval | tracking | host peak "
        "| device peak |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    deadline = time.perf_counter() + args.budget_s
    best: dict[str, tuple[int, float]] = {}
    with tempfile.TemporaryDirectory(prefix="lwh-gpu-population-") as tmp:
        work = Path(tmp)
        for engine, learner in itertools.product(engines, args.learners.split(",")):
            rate = None
            for k in sizes:
                left = deadline - time.perf_counter()
                projected = None if rate is None else k * args.steps / rate + 15.0
                if projected is not None and projected > left:
                    print(
                        f"| {label(engine)} | {learner} | {k} | skipped: ~{projected:,.0f} s projected, "
                        f"{left:,.0f} s left | | | | | |"
                    )
                    continue
                out = population(engine, k, args.steps, work, learner)
                rate = out["rate"]
                best[f"{label(engine)}, {learner}"] = (k, rate)
                device = "" if out["device_mib"] is None else f"{out['device_mib']:,.0f} MiB"
                print(
                    f"| {label(engine)} | {learner} | {k} | {rate:,.0f} | {out['loop_s']:.0f} s | "
                    f"{out['eval']:.1%} | {out['tracking']:.1%} | {out['rss_mib']:,.0f} MiB | {device} |",
                    flush=True,
                )

    print("\n3. Projections at the largest population measured (one process, one device):\n")
    print("| engine | at K | Fig. 6 grid (1.344e9 steps) | Table I LwH + A3C rows (1.26e8 steps) |")
    print("|---|---:|---:|---:|")
    for name, (k, rate) in best.items():
        print(f"| {name} | {k} | {FIG6_STEPS / rate / 60:,.0f} min | {TABLE1_STEPS / rate / 60:,.1f} min |")


if __name__ == "__main__":
    main()
