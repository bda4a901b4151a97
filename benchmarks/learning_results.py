"""Learning benchmark results from MLflow: final success rates (Table I) and curves (Fig. 4).

    python benchmarks/learning_results.py --experiment table1 [--tracking-uri sqlite:///mlflow.db]
        [--figure docs/figures/fig4.png]

Load (MLflow -> tidy rows) -> compute (per algorithm and prior: mean and spread over seeds)
-> plot (one panel per prior, one curve per algorithm).
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import matplotlib.pyplot as plt
import numpy as np
from mlflow.tracking import MlflowClient

PAPER_TABLE_I = {("lwh", "senavo"): 0.97, ("lwh", "naive"): 0.96, ("a3c", "none"): 0.00}


def load(client: MlflowClient, experiment: str) -> list[dict]:
    """One row per finished run: algo, prior, seed, steps (E,), success (E,)."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise SystemExit(f"no MLflow experiment named {experiment!r}")
    rows = []
    for run in client.search_runs([exp.experiment_id], filter_string="attributes.status = 'FINISHED'"):
        history = sorted(
            client.get_metric_history(run.info.run_id, "eval/success_rate"), key=lambda m: m.step
        )
        p = run.data.params
        rows.append(
            {
                "algo": p["algo"],
                "prior": p["prior"],
                "seed": int(p["seed"]),
                "steps": np.array([m.step for m in history]),
                "success": np.array([m.value for m in history]),
                "wall_s": (run.info.end_time - run.info.start_time) / 1000.0,
            }
        )
    return rows


def compute(rows: list[dict]) -> dict[tuple[str, str], dict]:
    """Per (algo, prior): seeds, final success per seed, mean curve and its spread."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["algo"], r["prior"])].append(r)
    out = {}
    for key, runs in sorted(groups.items()):
        n = min(len(r["steps"]) for r in runs)
        curves = np.stack([r["success"][:n] for r in runs])  # (seeds, E)
        finals = np.array([r["success"][-1] for r in runs])
        out[key] = {
            "seeds": sorted(r["seed"] for r in runs),
            "final": finals,
            "best": np.array([r["success"].max() for r in runs]),
            "steps": runs[0]["steps"][:n],
            "mean": curves.mean(axis=0),
            "min": curves.min(axis=0),
            "max": curves.max(axis=0),
            "wall_s": np.array([r["wall_s"] for r in runs]),
        }
    return out


def table(results: dict[tuple[str, str], dict]) -> str:
    """A markdown table of final success rates beside the paper's Table I."""
    lines = [
        "| algorithm | prior | seeds | final success, mean | per seed | best during training (mean) "
        "| paper | wall time per run |",
        "|---|---|---|---:|---|---:|---:|---:|",
    ]
    for (algo, prior), r in results.items():
        paper = PAPER_TABLE_I.get((algo, prior))
        per_seed = ", ".join(f"{v:.2f}" for v in r["final"])
        lines.append(
            f"| {algo} | {prior} | {len(r['seeds'])} | {r['final'].mean():.3f} | {per_seed} | "
            f"{r['best'].mean():.3f} | {'' if paper is None else f'{paper:.2f}'} "
            f"| {r['wall_s'].mean() / 60:.1f} min |"
        )
    return "\n".join(lines)


def plot(results: dict[tuple[str, str], dict]) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 4: success vs env steps, one panel per prior (A3C, prior-free, in both)."""
    priors = sorted({p for (_, p) in results if p != "none"}) or ["none"]
    fig, axes = plt.subplots(
        1, len(priors), figsize=(5.5 * len(priors), 4), squeeze=False, constrained_layout=True
    )
    for ax, prior in zip(axes[0], priors, strict=True):
        for (algo, p), r in results.items():
            if p not in (prior, "none"):
                continue
            label = f"{algo.upper()} ({len(r['seeds'])} seeds)"
            ax.plot(r["steps"], r["mean"], label=label)
            ax.fill_between(r["steps"], r["min"], r["max"], alpha=0.2)
        ax.set_title({"senavo": "(a) SenAvo-Pri", "naive": "(b) Naive-Pri"}.get(prior, prior))
        ax.set_xlabel("training step")
        ax.set_ylabel("success rate (mean action, 100 tasks)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    return fig, axes


def main() -> None:
    """Print the table; save the figure."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--experiment", default="table1")
    parser.add_argument("--tracking-uri", default="sqlite:///mlflow.db")
    parser.add_argument("--figure", default="docs/figures/fig4.png")
    args = parser.parse_args()
    results = compute(load(MlflowClient(args.tracking_uri), args.experiment))
    print(table(results))
    fig, _ = plot(results)
    fig.savefig(args.figure, dpi=110)
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
