"""Tuned against untuned baselines, at equal env steps: for each algorithm and prior of the
tuned runs (``+experiment=table1_tuned`` with a study's best settings), every seed's success
rate at the evaluation at ``--at`` env steps (default: the tuned runs' budget), its best up
to there and the step it first reached 0.9, and the same of the untuned runs
(``+experiment=table1``) at the same step, read from their learning curves. Prints a
Markdown table.

    python benchmarks/tuned_vs_untuned.py --tuned sqlite:///mlflow.db \\
        --untuned docs/results/table1.zip --at 14000000

A source is an export (``python -m analysis export``) or a tracking URI. Only FINISHED runs
(and, of the untuned, those that reached ``--at``) count; the others are listed.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import pandas as pd

from analysis.export import read_export
from analysis.load import Dataset, load

METRIC = "eval/success_rate"
#: The success rate whose first evaluation at or above it is reported (steps to learn).
REACHED = 0.9


def _first_at(curve: pd.DataFrame, level: float) -> int | None:
    """The first evaluation's step whose value is at least ``level`` (None: none is)."""
    hit = curve[curve["value"] >= level]
    return int(hit["step"].iloc[0]) if not hit.empty else None


def read(source: str, experiment: str) -> Dataset:
    """The runs of ``experiment`` in an export file or at a tracking URI."""
    if Path(source).is_file():
        return read_export(Path(source), [experiment])
    return load(source, [experiment], metrics=("eval/",))


def at_step(ds: Dataset, at: int | None) -> tuple[pd.DataFrame, int]:
    """One row per FINISHED run: algo, prior, seed, its success at the last evaluation at or
    before ``at`` (None: its own last) and its best up to there; and the step used."""
    runs = ds.runs[ds.runs["status"] == "FINISHED"].set_index("run_id")
    for _, row in ds.runs[ds.runs["status"] != "FINISHED"].iterrows():
        print(f"not finished: {row['run_name']} {row['status']}")
    curves = ds.metrics[(ds.metrics["metric"] == METRIC) & ds.metrics["run_id"].isin(runs.index)]
    if at is None:
        at = int(curves.groupby("run_id")["step"].max().min())
    rows = []
    for rid, curve in curves.groupby("run_id"):
        upto = curve[curve["step"] <= at].sort_values("step")
        if upto.empty or curve["step"].max() < at:
            print(f"short of {at:,} steps: {runs.loc[rid, 'run_name']}")
            continue
        r = runs.loc[rid]
        rows.append(
            {
                "algo": r["algo"],
                "prior": r["prior"],
                "seed": int(r["seed"]),
                "success": float(upto["value"].iloc[-1]),
                "best": float(upto["value"].max()),
                "first": _first_at(upto, REACHED),
                "step": int(upto["step"].iloc[-1]),
            }
        )
    return pd.DataFrame(rows), at


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tuned", required=True, help="an export or a tracking URI")
    p.add_argument("--tuned-experiment", default="table1_tuned")
    p.add_argument("--untuned", default="docs/results/table1.zip", help="an export or a tracking URI")
    p.add_argument("--untuned-experiment", default="table1")
    p.add_argument("--at", type=int, default=None, help="env steps (default: the tuned runs' budget)")
    args = p.parse_args()
    tuned, at = at_step(read(args.tuned, args.tuned_experiment), args.at)
    if tuned.empty:
        print(f"no finished tuned run in {args.tuned_experiment}")
        return 1
    untuned, _ = at_step(read(args.untuned, args.untuned_experiment), at)
    print(f"at {at:,} env steps")
    print(
        "| algorithm | prior | tuned: success, mean | per seed | untuned: success, mean | per seed "
        f"| tuned best, mean | untuned best, mean | tuned: first >= {REACHED} | untuned: first >= {REACHED} |"
    )
    print("|---|---|---:|---|---:|---|---:|---:|---|---|")
    for (algo, prior), t in tuned.groupby(["algo", "prior"]):
        u = untuned[(untuned["algo"] == algo) & (untuned["prior"] == prior)] if not untuned.empty else untuned
        t = t.sort_values("seed")

        def cells(df: pd.DataFrame) -> tuple[str, str, str, str]:
            if df.empty:
                return "-", "-", "-", "-"
            df = df.sort_values("seed")
            per_seed = ", ".join(f"{v:.2f}" for v in df["success"])
            first = ", ".join("never" if pd.isna(f) else f"{f / 1e6:.2f}M" for f in df["first"])
            mean, best = statistics.mean(df["success"]), statistics.mean(df["best"])
            return f"{mean:.3f}", per_seed, f"{best:.3f}", first

        tm, ts, tb, tf = cells(t)
        um, us, ub, uf = cells(u)
        print(f"| {algo} | {prior} | {tm} | {ts} | {um} | {us} | {tb} | {ub} | {tf} | {uf} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
