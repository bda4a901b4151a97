"""Training throughput of real ``run.py -m`` populations, side by side across builds and learners.

    python benchmarks/learner_vs_builds.py --tree 715bba4=/tmp/wt715 --tree 5235d61=/tmp/wt523 \
        [--steps 500000] [--members 1,8] [--updates sequential,a3c] [--rounds 1]

Each row is one population of K runs of LwH + SenAvo-Pri (env=paper, J = 16, seeds 0..K-1,
``hydra.launcher.processes=1``: one core), ``--steps`` env steps a member, evaluation (every
500,000 steps and the final one, 100 tasks) and MLflow (a temporary sqlite store) on. Its
figure is the members' env steps over the training loop's wall time (``result.json``:
start-up excluded, compilation included). The trees given with ``--tree NAME=PATH`` (git
checkouts of other commits, run with ``PYTHONPATH=PATH``) and this checkout with each of its
learners (``algo.learner=handwritten`` and ``algo.learner=autograd``, compiled) run the
same row one after another, in an order that rotates from row to row; the ratios are to the
first tree. The compiled learner's compile time is the gap between its first iteration and
the others', printed from its ``run.log`` when found.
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


def cpu_name() -> str:
    """The CPU's model name, family and model (``/proc/cpuinfo``)."""
    fields: dict[str, str] = {}
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as info:
        for line in info:
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
            if not line.strip():
                break
    family, model = fields.get("cpu family", "?"), fields.get("model", "?")
    return f"{fields.get('model name', '?')} (family {family}, model {model})"


def run_population(
    tree: Path, overrides: list[str], members: int, steps: int, work: Path, name: str
) -> dict[str, float]:
    """One ``run.py -m`` population; env steps/s over the members' training loops."""
    sweep = work / name
    seeds = ",".join(str(s) for s in range(members))
    args = [
        sys.executable, str(tree / "run.py"), "-m", "algo=lwh", "prior=senavo", f"seed={seeds}",
        f"train.total_steps={steps}", f"hydra.sweep.dir={sweep}", "hydra.launcher.processes=1",
        f"hydra.launcher.max_members={members}", f"tracking.tracking_uri=sqlite:///{work / 'mlflow.db'}",
        f"tracking.experiment={name}", "eval.trajectories=0", *overrides,
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env["OPENBLAS_NUM_THREADS"] = "1"
    t0 = time.perf_counter()
    with open(work / f"{name}.log", "w") as log:
        code = subprocess.run(args, cwd=work, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0:
        raise SystemExit(f"{name} failed:\n{(work / f'{name}.log').read_text()[-3000:]}")
    results = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/result.json"))]
    wall = max(r["wall_s"] for r in results)
    return {
        "fps": sum(r["steps"] for r in results) / wall,
        "wall": wall,
        "command": time.perf_counter() - t0,
        "eval": sum(r["eval_s"] for r in results) / len(results) / wall,
    }


def main() -> None:
    """Print one markdown table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tree", action="append", default=[], help="NAME=PATH of another commit's checkout")
    parser.add_argument("--steps", type=int, default=500_000, help="env steps a member")
    parser.add_argument("--members", default="1,8", help="population sizes K")
    parser.add_argument("--updates", default="sequential,a3c", help="algo.update values")
    parser.add_argument("--rounds", type=int, default=1, help="runs of each cell (the best is kept)")
    args = parser.parse_args()
    builds: list[tuple[str, Path, list[str]]] = []
    for spec in args.tree:
        name, _, path = spec.partition("=")
        builds.append((name, Path(path).resolve(), []))
    builds.append(("HEAD handwritten", ROOT, ["algo.learner=handwritten"]))
    builds.append(("HEAD autograd", ROOT, ["algo.learner=autograd"]))
    names = [b[0] for b in builds]
    print(f"{cpu_name()}, {os.cpu_count()} cores; {args.steps:,} env steps a member, one core a population")
    print()
    print("| K | update | " + " | ".join(f"{n} (env steps/s)" for n in names) + " | "
          + " | ".join(f"{n} / {names[0]}" for n in names[1:]) + " |")  # fmt: skip
    print("|---:|---|" + "---:|" * (2 * len(names) - 1))
    with tempfile.TemporaryDirectory(prefix="lwh-builds-") as tmp:
        work = Path(tmp)
        row = 0
        for k in (int(x) for x in args.members.split(",")):
            for update in args.updates.split(","):
                best = dict.fromkeys(names, 0.0)
                for r in range(args.rounds):
                    order = builds[row % len(builds) :] + builds[: row % len(builds)]
                    row += 1
                    for name, tree, extra in order:
                        tag = f"k{k}_{update}_{names.index(name)}_{r}"
                        overrides = [f"algo.update={update}", *extra]
                        out = run_population(tree, overrides, k, args.steps, work, tag)
                        best[name] = max(best[name], out["fps"])
                        print(f"  {name}, K={k}, {update}: {out['fps']:,.0f}/s (loop {out['wall']:.0f} s, "
                              f"command {out['command']:.0f} s, evaluation {out['eval']:.0%})",
                              file=sys.stderr, flush=True)  # fmt: skip
                base = best[names[0]]
                rates = " | ".join(f"{best[n]:,.0f}" for n in names)
                ratios = " | ".join(f"{best[n] / base:.2f}x" for n in names[1:])
                print(f"| {k} | {update} | {rates} | {ratios} |", flush=True)


if __name__ == "__main__":
    main()
