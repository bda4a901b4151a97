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
        "eval.trajectories=0",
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


def main() -> None:
    """Print the rows as a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600_000, help="env steps per LwH / POfD run")
    parser.add_argument("--ddpgfd-steps", type=int, default=300_000, help="env steps per DDPGfD run")
    args = parser.parse_args()
    cpu = "unknown CPU"
    with contextlib.suppress(OSError, StopIteration), open("/proc/cpuinfo") as info:
        cpu = next(ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name"))
    print(f"{cpu}, {os.cpu_count()} cores")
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
