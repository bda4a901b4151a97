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
first tree. The autograd learner's graphs come from inductor's cache, which a probe fills
first: for each row, one process compiles that row's graphs (an evaluation's, then the
training's) into an empty cache (cold) and a second loads them (warm); each prints the first
iteration's time less a later one's (the training graphs' compile time).
``--compile-only`` prints those times and stops.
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
    tree: Path, overrides: list[str], members: int, steps: int, work: Path, name: str, cache: Path
) -> dict[str, float]:
    """One ``run.py -m`` population (inductor's cache ``cache``); env steps/s over the members'
    training loops."""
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
    env["TORCHINDUCTOR_CACHE_DIR"] = str(cache)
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


PROBE = """
import sys, time
import torch
torch.set_num_threads(1)
from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext
k, update = int(sys.argv[1]), sys.argv[2]
ctxs = [RunContext(make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, s)
        for s in range(k)]
run = LwHRunner(LwHConfig(update=update, learner="autograd"), ctxs)
# The evaluation's graph (100 tasks on 64 envs a member), into the cache as the training's.
from lwh.evaluation import evaluate_policies
evaluate_policies([run.eval_policy(i) for i in range(k)], make_params("paper"), 100)
times = []
for _ in range(4):
    t = time.perf_counter()
    run.iterate()
    times.append(time.perf_counter() - t)
print(times[0] - min(times[1:]))
"""


def compile_seconds(k: int, update: str, cache: Path) -> tuple[float, float]:
    """The autograd learner's compile time for a row, (cold, warm): the first iteration's
    time less a later one's, with inductor's cache ``cache`` empty, then filled."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TORCHINDUCTOR_CACHE_DIR": str(cache)}
    env |= {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = []
    for _ in range(2):
        done = subprocess.run(
            [sys.executable, "-c", PROBE, str(k), update], env=env, capture_output=True, text=True
        )
        if done.returncode != 0:
            raise SystemExit(f"compile probe K={k} {update} failed:\n{done.stderr[-3000:]}")
        out.append(float(done.stdout.split()[-1]))
    return out[0], out[1]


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
    parser.add_argument("--compile-only", action="store_true", help="print the compile times and stop")
    args = parser.parse_args()
    builds: list[tuple[str, Path, list[str]]] = []
    for spec in args.tree:
        name, _, path = spec.partition("=")
        builds.append((name, Path(path).resolve(), []))
    builds.append(("HEAD handwritten", ROOT, ["algo.learner=handwritten"]))
    builds.append(("HEAD autograd", ROOT, ["algo.learner=autograd"]))
    names = [b[0] for b in builds]
    print(f"{cpu_name()}, {os.cpu_count()} cores; {args.steps:,} env steps a member, one core a population")
    rows = [(int(k), u) for k in args.members.split(",") for u in args.updates.split(",")]
    table = ["| K | update | " + " | ".join(f"{n} (env steps/s)" for n in names) + " | "
             + " | ".join(f"{n} / {names[0]}" for n in names[1:]) + " |",
             "|---:|---|" + "---:|" * (2 * len(names) - 1)]  # fmt: skip
    compiles = ["| K | update | compile, cold cache (s) | compile, warm cache (s) |", "|---:|---|---:|---:|"]
    with tempfile.TemporaryDirectory(prefix="lwh-builds-") as tmp:
        work = Path(tmp)
        for i, (k, update) in enumerate(rows):
            # Each row's graphs in a cache of their own: cold is cold, and the row's runs load them.
            cache = work / f"inductor_k{k}_{update}"
            cold, warm = compile_seconds(k, update, cache)
            compiles.append(f"| {k} | {update} | {cold:.1f} | {warm:.1f} |")
            note = f"  compile K={k} {update}: cold {cold:.1f} s, warm {warm:.1f} s"
            print(note, file=sys.stderr, flush=True)
            if args.compile_only:
                continue
            best = dict.fromkeys(names, 0.0)
            for r in range(args.rounds):
                turn = i * args.rounds + r
                order = builds[turn % len(builds) :] + builds[: turn % len(builds)]
                for name, tree, extra in order:
                    tag = f"k{k}_{update}_{names.index(name)}_{r}"
                    overrides = [f"algo.update={update}", *extra]
                    out = run_population(tree, overrides, k, args.steps, work, tag, cache)
                    best[name] = max(best[name], out["fps"])
                    print(f"  {name}, K={k}, {update}: {out['fps']:,.0f}/s (loop {out['wall']:.0f} s, "
                          f"command {out['command']:.0f} s, evaluation {out['eval']:.0%})",
                          file=sys.stderr, flush=True)  # fmt: skip
            base = best[names[0]]
            rates = " | ".join(f"{best[n]:,.0f}" for n in names)
            ratios = " | ".join(f"{best[n] / base:.2f}x" for n in names[1:])
            table.append(f"| {k} | {update} | {rates} | {ratios} |")
    print()
    if not args.compile_only:
        print("\n".join(table))
        print()
    print("The autograd learner's compilation (first iteration less a later one, in process):")
    print()
    print("\n".join(compiles))


if __name__ == "__main__":
    main()
