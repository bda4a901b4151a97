"""Same results before and after a change: fixed-seed runs trained by two commits, side by
side in one invocation on one machine, and their ``eval/*`` and ``loss/*`` histories and run
keys compared value for value.

    python benchmarks/same_results.py --baseline 715bba4            # against that commit
    python benchmarks/same_results.py --baseline 715bba4 --steps 200000 --keep /tmp/same
    python benchmarks/same_results.py --baseline 715bba4 --candidate HEAD   # a commit, not the tree

Three cases, each trained by both trees with ``run.py`` and MLflow tracking on:

- ``single``: one run, LwH + Naive-Pri, seed 0;
- ``population``: a population of 3 (``-m seed=0,1,2``, one process of 3 members);
- ``multirun``: a multirun with the default launcher (``-m seed=0,1 sigma_h=0.3,0.5``, as
  many processes as cores).

The baseline (and ``--candidate``, if given; default: this working tree) is checked out as
a detached git worktree; both trees run with this
interpreter, each importing its own ``lwh``, ``analysis`` and ``hydra_plugins`` (the
editable install's path hook is taken out). Exit status 1 if any history differs.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Runs ``run.py`` of one tree with only that tree's packages importable.
_ISOLATED = r"""
import runpy, sys
tree = sys.argv[1]
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()
                    and "editable" not in getattr(f, "__name__", "").lower()]
sys.path_hooks[:] = [h for h in sys.path_hooks if "editable" not in repr(h).lower()]
sys.path[:] = [tree] + [p for p in sys.path if "__editable__" not in p and p not in ("", ".")]
sys.path_importer_cache.clear()
sys.argv = [tree + "/run.py", *sys.argv[2:]]
runpy.run_path(tree + "/run.py", run_name="__main__")
"""

CASES: dict[str, list[str]] = {
    "single": ["algo=lwh", "prior=naive", "seed=0"],
    "population": [
        "-m",
        "algo=lwh",
        "prior=naive",
        "seed=0,1,2",
        "hydra.launcher.processes=1",
        "hydra.launcher.max_members=3",
    ],
    "multirun": ["-m", "algo=lwh", "prior=naive", "seed=0,1", "sigma_h=0.3,0.5"],
}


def _budget(steps: int) -> list[str]:
    return [
        f"train.total_steps={steps}",
        f"eval.every={max(steps // 4, 1)}",
        "train.log_every=20000",
        f"train.checkpoint_every={max(steps // 2, 1)}",
        "eval.trajectories=2",
    ]


def train_case(tree: Path, case: str, out: Path, steps: int) -> float:
    """Train ``case`` with ``tree``'s code into ``out`` (its own MLflow store); seconds."""
    out.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{out / 'mlflow.db'}",
        "LWH_EXPERIMENTS": str(tree / "experiments"),
        # Worker processes (spawn, fork server) start interpreters of their own: the tree
        # goes first on their path too, before the editable install's finder.
        "PYTHONPATH": str(tree),
    }
    args = [
        *CASES[case],
        *_budget(steps),
        f"tracking.experiment={case}",
        f"hydra.run.dir={out / 'run'}",
        f"hydra.sweep.dir={out / 'multirun'}",
    ]
    t0 = time.perf_counter()
    with open(out / "log.txt", "w") as log:
        proc = subprocess.run(
            [sys.executable, "-c", _ISOLATED, str(tree), *args],
            cwd=out,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    if proc.returncode != 0:
        raise RuntimeError(f"{case} on {tree} failed: see {out / 'log.txt'}")
    return time.perf_counter() - t0


def histories(db: Path) -> dict[tuple, dict[str, list[tuple[int, float]]]]:
    """Each run's ``eval/*`` and ``loss/*`` histories and run key, by (seed, sigma_h, beta)."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        runs = con.execute("SELECT run_uuid FROM runs WHERE lifecycle_stage = 'active'").fetchall()
        out: dict[tuple, dict[str, list[tuple[int, float]]]] = {}
        for (run_id,) in runs:
            params = dict(con.execute("SELECT key, value FROM params WHERE run_uuid = ?", (run_id,)))
            tags = dict(con.execute("SELECT key, value FROM tags WHERE run_uuid = ?", (run_id,)))
            member = (params["seed"], params["sigma_h"], params["beta"])
            series: dict[str, list[tuple[int, float]]] = {"run_key": [(0, tags.get("lwh.run_key", ""))]}
            rows = con.execute(
                "SELECT key, step, value FROM metrics WHERE run_uuid = ? "
                "AND (key LIKE 'eval/%' OR key LIKE 'loss/%') ORDER BY key, step, timestamp",
                (run_id,),
            )
            for key, step, value in rows:
                series.setdefault(key, []).append((int(step), float(value)))
            out[member] = series
        return out
    finally:
        con.close()


def compare(a: dict, b: dict) -> list[str]:
    """The differences between two cases' histories (empty: identical)."""
    diffs = []
    if set(a) != set(b):
        return [f"members differ: {sorted(a)} vs {sorted(b)}"]
    for member in sorted(a):
        sa, sb = a[member], b[member]
        for key in sorted(set(sa) | set(sb)):
            if sa.get(key) != sb.get(key):
                na, nb = len(sa.get(key, [])), len(sb.get(key, []))
                diffs.append(f"member {member}: {key} differs ({na} vs {nb} points)")
    return diffs


def _worktree(path: Path, commit: str) -> Path:
    """A detached worktree of ``commit`` at ``path`` (kept if it is there already)."""
    if not path.exists():
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(path), commit],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
    return path


def _describe(tree: Path) -> str:
    out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=tree, capture_output=True, text=True)
    return out.stdout.strip()


def main(argv: list[str] | None = None) -> int:
    """Train every case with both trees and compare; print a table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--baseline", required=True, help="the commit to compare with")
    parser.add_argument("--candidate", help="a commit to compare instead of this working tree")
    parser.add_argument("--steps", type=int, default=200_000, help="env steps per run (default 2e5)")
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--keep", type=Path, help="where to keep the trees' outputs (default: a temp dir)")
    args = parser.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="same_results_"))
    work.mkdir(parents=True, exist_ok=True)
    base_tree = _worktree(work / "baseline_tree", args.baseline)
    this_tree = ROOT if args.candidate is None else _worktree(work / "candidate_tree", args.candidate)
    commit = _describe(base_tree)
    here = _describe(this_tree)
    print(f"baseline {commit} vs this tree {here}; {args.steps:,} steps per run; outputs in {work}")
    print(f"{'case':<12}{'runs':>5}{'series':>8}{'points':>8}{'baseline s':>12}{'this s':>9}  same")
    failed = False
    for case in args.cases:
        t_base = train_case(base_tree, case, work / case / "baseline", args.steps)
        t_here = train_case(this_tree, case, work / case / "this", args.steps)
        a = histories(work / case / "baseline" / "mlflow.db")
        b = histories(work / case / "this" / "mlflow.db")
        diffs = compare(a, b)
        series = sum(len(s) - 1 for s in b.values())
        points = sum(len(v) for s in b.values() for k, v in s.items() if k != "run_key")
        print(
            f"{case:<12}{len(b):>5}{series:>8}{points:>8}{t_base:>12.1f}{t_here:>9.1f}  "
            f"{'yes' if not diffs else 'NO'}"
        )
        for d in diffs:
            print(f"    {d}")
        failed |= bool(diffs) or not b
    if not args.keep:
        for tree in {base_tree, this_tree} - {ROOT}:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
