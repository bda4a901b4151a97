"""A fixed-seed run trained by this checkout and by other commits' checkouts, side by side:
are its evaluation and loss histories, and its final weights, the same?

    python benchmarks/same_behaviour.py --tree BEFORE=/path/to/checkout [--steps 200000] \
        [--overrides algo=lwh prior=naive seed=0]

Each tree runs ``run.py`` (``PYTHONPATH`` its own, one thread) with the same overrides,
``train.total_steps=--steps`` and four evaluations, writing to an sqlite store of its own;
every ``eval/*`` and ``loss/*`` point (step and value) is then compared with this
checkout's, and so is the final checkpoint's parameter vector. Prints one markdown table
and exits 1 if anything differs.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def train(tree: Path, overrides: list[str], steps: int, work: Path, name: str) -> Path:
    """One run of ``tree``'s ``run.py``; its run directory."""
    run_dir = work / name
    args = [
        sys.executable, str(tree / "run.py"), *overrides, f"train.total_steps={steps}",
        f"eval.every={steps // 4}", f"hydra.run.dir={run_dir}", "eval.trajectories=0",
        f"tracking.tracking_uri=sqlite:///{work / name}.db", "tracking.experiment=same_behaviour",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(work / f"{name}.log", "w") as log:
        code = subprocess.run(args, cwd=work, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0:
        raise SystemExit(f"{name} failed:\n{(work / f'{name}.log').read_text()[-3000:]}")
    return run_dir


def histories(db: Path) -> dict[str, list[tuple[int, float]]]:
    """Every ``eval/*`` and ``loss/*`` metric of the store's one run: (step, value), by step."""
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT key, step, value FROM metrics WHERE key LIKE 'eval/%' OR key LIKE 'loss/%' "
            "ORDER BY key, step, timestamp"
        ).fetchall()
    out: dict[str, list[tuple[int, float]]] = {}
    for key, step, value in rows:
        out.setdefault(key, []).append((int(step), float(value)))
    return out


def final_weights(run_dir: Path) -> np.ndarray | None:
    """The final checkpoint's parameter vector (None where it is not LwH's flat layout)."""
    from lwh.checkpoint import read_checkpoint

    state = read_checkpoint(run_dir / "checkpoints" / "last.pt")
    flat = state.get("runner", {}).get("net", {}).get("flat")
    return None if flat is None else np.asarray(flat)


def main() -> int:
    """Print the comparison; 1 if anything differs."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--tree", action="append", required=True, help="NAME=PATH of another commit's checkout"
    )
    parser.add_argument("--steps", type=int, default=200_000, help="env steps of the run")
    parser.add_argument("--overrides", nargs="*", default=["algo=lwh", "prior=naive", "seed=0"])
    args = parser.parse_args()
    trees = [(n, Path(p).resolve()) for n, _, p in (t.partition("=") for t in args.tree)]
    trees.append(("HEAD", ROOT))
    with tempfile.TemporaryDirectory(prefix="lwh-same-") as tmp:
        work = Path(tmp)
        runs = {
            name: train(tree, args.overrides, args.steps, work, f"run{i}")
            for i, (name, tree) in enumerate(trees)
        }
        found = {name: histories(work / f"{runs[name].name}.db") for name in runs}
        weights = {name: final_weights(runs[name]) for name in runs}
    mine, same = found["HEAD"], True
    print(f"{' '.join(args.overrides)}, {args.steps:,} env steps")
    print()
    print("| metric | points | " + " | ".join(f"{n} equal" for n, _ in trees[:-1]) + " |")
    print("|---|---:|" + "---|" * (len(trees) - 1))
    for key in sorted(set().union(*found.values())):
        cells = []
        for name, _ in trees[:-1]:
            equal = found[name].get(key) == mine.get(key)
            same &= equal
            cells.append("yes" if equal else "**no**")
        print(f"| {key} | {len(mine.get(key, []))} | " + " | ".join(cells) + " |")
    cells = []
    for name, _ in trees[:-1]:
        a, b = weights[name], weights["HEAD"]
        equal = a is not None and b is not None and a.shape == b.shape and bool(np.array_equal(a, b))
        same &= equal
        cells.append("yes" if equal else "**no**")
    print("| final parameters (bitwise) | 1 | " + " | ".join(cells) + " |")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
