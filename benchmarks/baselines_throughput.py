"""Throughput of the baselines beside LwH, in one invocation (issue 8's performance targets):
POfD against LwH on one core (target: at least 80%), and DDPGfD's aggregate over the whole
machine for Table I's column (2 priors x 3 seeds; target: at least 6,000 env-steps/s, so
that 8.4e7 steps fit in 4 hours).

Each row is a real ``run.py -m`` multirun (env=paper, sparse, J = 16, evaluation every
500,000 steps on 100 tasks, MLflow into a temporary sqlite store); the figure is env steps
of all its runs over the longest training loop's wall time (start-up and demonstration
generation excluded, as ``result.json`` times the loop). Run it on an otherwise idle
machine::

    python benchmarks/baselines_throughput.py [--steps 600000] [--ddpgfd-steps 300000]
    python benchmarks/baselines_throughput.py --in-process   # runners only, interleaved

``--in-process`` times the runners' ``iterate`` alone (no evaluation, no tracking), a
population of 3 per algorithm, in rounds that alternate between the algorithms: their ratios
hold even on a busy machine, since every algorithm sees the same load.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def multirun(overrides: list[str], work: Path, name: str) -> dict[str, float]:
    """One multirun; its aggregate env steps/s and wall time."""
    sweep = work / name
    args = [
        sys.executable, str(ROOT / "run.py"), "-m", *overrides, f"hydra.sweep.dir={sweep}",
        f"tracking.tracking_uri=sqlite:///{work / 'mlflow.db'}", "tracking.experiment=throughput",
        "eval.trajectories=0", "sweep.reuse=false",  # rows that share runs still train them all
    ]  # fmt: skip
    t0 = time.perf_counter()
    with open(work / f"{name}.log", "w") as log:
        code = subprocess.run(args, cwd=work, stdout=log, stderr=subprocess.STDOUT).returncode
    if code != 0:
        raise SystemExit(f"{name} failed:\n{(work / f'{name}.log').read_text()[-3000:]}")
    results = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/result.json"))]
    loop = max(r["wall_s"] for r in results)
    return {
        "fps": sum(r["steps"] for r in results) / loop,
        "runs": len(results),
        "command_s": time.perf_counter() - t0,
    }


def in_process(rounds: int = 6, iterations: int = 40) -> dict[str, float]:
    """Env steps/s of LwH, POfD and DDPGfD runners (3 members each, SenAvo-Pri, J = 16),
    timed in alternating rounds after a warm-up (DDPGfD past its random-action start)."""
    import dataclasses

    import torch
    from threadpoolctl import threadpool_limits

    from lwh.algos import ALGOS, RunContext
    from lwh.envs import make_params
    from lwh.priors import NaiveLegs

    torch.set_num_threads(1)
    threadpool_limits(1)
    base = RunContext(make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, 0)
    ctxs = [dataclasses.replace(base, seed=s) for s in range(3)]
    runners = {name: ALGOS[name].make(ALGOS[name].defaults, ctxs) for name in ("lwh", "pofd", "ddpgfd")}
    for name, runner in runners.items():
        warm = 10_000 // 16 + 50 if name == "ddpgfd" else 20
        for _ in range(warm):
            runner.iterate()
    seconds = dict.fromkeys(runners, 0.0)
    steps = dict.fromkeys(runners, 0)
    for _ in range(rounds):
        for name, runner in runners.items():
            n = iterations * (20 if name == "ddpgfd" else 1)  # DDPGfD steps once per iterate, LwH 20 times
            before, t0 = runner.global_steps, time.perf_counter()
            for _ in range(n):
                runner.iterate()
            seconds[name] += time.perf_counter() - t0
            steps[name] += (runner.global_steps - before) * runner.members
    for runner in runners.values():
        runner.close()
    return {name: steps[name] / seconds[name] for name in runners}


def main() -> None:
    """Print the rows as a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600_000, help="env steps per LwH / POfD run")
    parser.add_argument("--ddpgfd-steps", type=int, default=300_000, help="env steps per DDPGfD run")
    parser.add_argument("--in-process", action="store_true", help="runners only, interleaved (see above)")
    args = parser.parse_args()
    cpu = "unknown CPU"
    with contextlib.suppress(OSError, StopIteration), open("/proc/cpuinfo") as info:
        cpu = next(ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name"))
    print(f"{cpu}, {os.cpu_count()} cores")
    if args.in_process:
        fps = in_process()
        print("| runner (3 members, one core) | env steps/s | of LwH |\n|---|---:|---:|")
        for name, v in fps.items():
            print(f"| {name} | {v:,.0f} | {v / fps['lwh']:.0%} |")
        return
    one_core = ["seed=0,1,2", "hydra.launcher.processes=1", "prior=senavo"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="lwh-baselines-") as tmp:
        work = Path(tmp)
        steps = f"train.total_steps={args.steps}"
        dsteps = f"train.total_steps={args.ddpgfd_steps}"
        lwh = multirun(["algo=lwh", steps, *one_core], work, "lwh")
        rows.append(("LwH, 3 seeds as one population, one core", lwh))
        pofd = multirun(["algo=pofd", steps, *one_core], work, "pofd")
        rows.append(("POfD, 3 seeds as one population, one core", pofd))
        ddpgfd = multirun(["algo=ddpgfd", dsteps, *one_core], work, "ddpgfd")
        rows.append(("DDPGfD, 3 seeds as one population, one core", ddpgfd))
        machine = multirun(
            ["algo=ddpgfd", dsteps, "seed=0,1,2", "prior=senavo,naive"], work, "ddpgfd_machine"
        )
        rows.append((f"DDPGfD, Table I column (2 priors x 3 seeds), {os.cpu_count()} processes", machine))
    print()
    print("| what | runs | env steps/s (all runs) | command wall |")
    print("|---|---:|---:|---:|")
    for name, r in rows:
        print(f"| {name} | {r['runs']} | {r['fps']:,.0f} | {r['command_s']:.0f} s |")
    print()
    print(f"POfD / LwH: {pofd['fps'] / lwh['fps']:.0%} (target >= 80%)")
    hours = 2 * 3 * 14_000_000 / machine["fps"] / 3600
    print(
        f"DDPGfD column of Table I (8.4e7 env steps) at {machine['fps']:,.0f}/s: "
        f"{hours:.1f} h (target <= 4 h)"
    )


if __name__ == "__main__":
    main()
