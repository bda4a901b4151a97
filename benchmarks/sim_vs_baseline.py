"""The simulator's numpy speed in two or more source trees, side by side in one invocation.

    python benchmarks/sim_vs_baseline.py /tmp/wt715 /tmp/wthead . [--sizes 16 256 4096] [--rounds 4]

Each tree is a checkout of this repository. For each number of envs, the trees are measured
in turn, ABAB..., ``--rounds`` times each, every measurement in a fresh subprocess running
``PYTHONPATH=<tree> python this_file --worker`` (the subprocess checks that ``lwh`` comes
from that tree) with one thread (OMP/MKL/OPENBLAS_NUM_THREADS=1, torch's too where it is
loaded). A measurement is ``UavNavVectorEnv(num_envs, preset="paper")``, numpy engine,
reset with seed 0, stepped with uniform random actions in [-1, 1] drawn beforehand (the
same actions in every tree), SAME_STEP autoreset (so resets are part of the rate); it
reports the best of a few windows of stepping. A tree's figure is the best of its rounds;
the ratio is to the first tree (``--baseline`` picks another).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_SHOWN_VARS = (*_THREAD_VARS, "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def worker(num_envs: int, seconds: float, windows: int, preset: str) -> dict[str, object]:
    """Steps/s of one tree's simulator (the tree on ``PYTHONPATH``), best of ``windows``."""
    import numpy as np

    import lwh
    from lwh.envs import UavNavVectorEnv

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    # Trees before the array-API simulator have no engine argument (numpy was the only one).
    kwargs = {"engine": "numpy"} if "engine" in inspect.signature(UavNavVectorEnv).parameters else {}
    env = UavNavVectorEnv(num_envs, preset=preset, **kwargs)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1.0, 1.0, size=(64, num_envs, 2))
    for k in range(10):  # warm-up
        env.step(actions[k])
    best, k = 0.0, 0
    for _ in range(windows):
        steps = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / windows:
            for _ in range(8):
                env.step(actions[k % 64])
                k += 1
            steps += 8 * num_envs
        best = max(best, steps / (time.perf_counter() - t0))
    return {"steps_per_s": best, "lwh": str(Path(lwh.__file__).resolve().parent), "numpy": np.__version__}


def cpu_model() -> str:
    """'model name', 'cpu family' and 'model' of /proc/cpuinfo (else what platform knows)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "cpu family", "model") and key not in fields:
                    fields[key] = value.strip()
    except OSError:
        pass
    if not fields:
        return platform.processor() or platform.machine()
    name, family, model = (fields.get(k, "?") for k in ("model name", "cpu family", "model"))
    return f"{name}, family {family}, model {model}"


def measure(tree: Path, num_envs: int, seconds: float, windows: int, preset: str) -> dict[str, object]:
    """One measurement of ``tree`` in a fresh subprocess."""
    env = {**os.environ, "PYTHONPATH": str(tree), **dict.fromkeys(_THREAD_VARS, "1")}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--preset", preset]
    cmd += ["--num-envs", str(num_envs), "--seconds", str(seconds), "--windows", str(windows)]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    if Path(result["lwh"]) != (tree / "lwh").resolve():
        raise RuntimeError(f"lwh was imported from {result['lwh']}, not from the tree {tree}")
    return result


def main() -> None:
    """Print the side-by-side table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("trees", nargs="*", type=Path, help="checkouts of this repository")
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 256, 4096])
    parser.add_argument("--rounds", type=int, default=4, help="measurements per tree and size (best kept)")
    parser.add_argument("--seconds", type=float, default=1.5, help="stepping time per measurement")
    parser.add_argument("--windows", type=int, default=3, help="windows per measurement (best kept)")
    parser.add_argument("--baseline", type=int, default=0, help="index of the tree the ratios are to")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--num-envs", type=int, default=16, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.num_envs, args.seconds, args.windows, args.preset)))
        return
    if len(args.trees) < 2:
        parser.error("give at least two trees")
    trees = [t.resolve() for t in args.trees]
    commits = []
    for t in trees:
        rev = subprocess.run(
            ["git", "-C", str(t), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "-C", str(t), "status", "--porcelain", "--", "lwh"], capture_output=True, text=True
        )
        commits.append(rev.stdout.strip() + (" + edits" if dirty.stdout.strip() else ""))
    print(f"cpu: {cpu_model()}, {os.cpu_count()} cores; python {platform.python_version()}")
    print("environment:", ", ".join(f"{k}={os.environ.get(k, '(unset)')}" for k in _SHOWN_VARS))
    print(f"workers: {', '.join(f'{k}=1' for k in _THREAD_VARS)}; preset {args.preset}, random actions")
    for i, (t, c) in enumerate(zip(trees, commits, strict=True)):
        print(f"tree {i}: {t} ({c})")
    best: dict[tuple[int, int], float] = {}
    numpy_version = ""
    for n in args.sizes:
        for _ in range(args.rounds):
            for i, t in enumerate(trees):
                res = measure(t, n, args.seconds, args.windows, args.preset)
                numpy_version = str(res["numpy"])
                best[i, n] = max(best.get((i, n), 0.0), float(res["steps_per_s"]))
    print(f"numpy {numpy_version}; best of {args.rounds} alternating rounds per tree\n")
    head = " | ".join(f"tree {i} ({c}) steps/s" for i, c in enumerate(commits))
    ratios = " | ".join(f"tree {i} / tree {args.baseline}" for i in range(len(trees)) if i != args.baseline)
    print(f"| envs | {head} | {ratios} |")
    print("|---:|" + "---:|" * (2 * len(trees) - 1))
    for n in args.sizes:
        rates = " | ".join(f"{best[i, n]:,.0f}" for i in range(len(trees)))
        base = best[args.baseline, n]
        rel = " | ".join(f"{best[i, n] / base:.2f}x" for i in range(len(trees)) if i != args.baseline)
        print(f"| {n} | {rates} | {rel} |", flush=True)


if __name__ == "__main__":
    main()
