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


def load(client: MlflowClient, experiments: list[str]) -> list[dict]:
    """One row per finished run: algo, prior, minibatches, seed, steps (E,), success (E,)."""
    rows = []
    for name in experiments:
        rows += _load_one(client, name)
    return rows


def _load_one(client: MlflowClient, experiment: str) -> list[dict]:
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
                "minibatches": int(p["algo.minibatches"]),
                "budget": int(p["train.total_steps"]),
                "seed": int(p["seed"]),
                "steps": np.array([m.step for m in history]),
                "success": np.array([m.value for m in history]),
                "wall_s": (run.info.end_time - run.info.start_time) / 1000.0,
            }
        )
    return rows


Key = tuple[str, str, int, int]  # algo, prior, minibatches, step budget


def compute(rows: list[dict]) -> dict[Key, dict]:
    """Per (algo, prior, minibatches, budget): seeds, final success per seed, curves."""
    groups: dict[Key, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["algo"], r["prior"], r["minibatches"], r["budget"])].append(r)
    out = {}
    for key, runs in sorted(groups.items()):
        runs = sorted(runs, key=lambda r: r["seed"])
        n = min(len(r["steps"]) for r in runs)
        curves = np.stack([r["success"][:n] for r in runs])  # (seeds, E)
        finals = np.array([r["success"][-1] for r in runs])
        out[key] = {
            "seeds": sorted(r["seed"] for r in runs),
            "final": finals,
            "best": np.array([r["success"].max() for r in runs]),
            "steps": runs[0]["steps"][:n],
            "curves": curves,
            "mean": curves.mean(axis=0),
            "min": curves.min(axis=0),
            "max": curves.max(axis=0),
            "wall_s": np.array([r["wall_s"] for r in runs]),
        }
    return out


def table(results: dict[Key, dict]) -> str:
    """A markdown table of final success rates beside the paper's Table I."""
    lines = [
        "| algorithm | prior | minibatches | steps | seeds | final success, mean | per seed "
        "| best during training (mean) | paper | wall time per run |",
        "|---|---|---:|---:|---|---:|---|---:|---:|---:|",
    ]
    for (algo, prior, mb, budget), r in results.items():
        paper = PAPER_TABLE_I.get((algo, prior)) if budget == 14_000_000 else None
        per_seed = ", ".join(f"{v:.2f}" for v in r["final"])
        lines.append(
            f"| {algo} | {prior} | {mb} | {budget:.1e} | {', '.join(map(str, r['seeds']))} "
            f"| {r['final'].mean():.3f} | {per_seed} | "
            f"{r['best'].mean():.3f} | {'' if paper is None else f'{paper:.2f}'} "
            f"| {r['wall_s'].mean() / 60:.1f} min |"
        )
    return "\n".join(lines)


def plot(results: dict[Key, dict]) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 4: success vs env steps, one panel per prior (A3C, prior-free, in each);
    thin lines are seeds, thick lines their mean."""
    priors = [p for p in ("senavo", "naive") if any(k[1] == p for k in results)] or ["none"]
    fig, axes = plt.subplots(
        1, len(priors), figsize=(6 * len(priors), 4.2), squeeze=False, constrained_layout=True
    )
    colors = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4)
    style = {}
    for key in results:
        style[key] = next(colors)
    for ax, prior in zip(axes[0], priors, strict=True):
        for key, r in results.items():
            algo, p, mb, budget = key
            if p not in (prior, "none"):
                continue
            seeds = ",".join(map(str, r["seeds"]))
            label = f"{algo.upper()}, minibatches={mb}, {budget / 1e6:g}M steps (seeds {seeds})"
            for curve in r["curves"]:
                ax.plot(r["steps"], curve, color=style[key], alpha=0.35, linewidth=0.8)
            ax.plot(r["steps"], r["mean"], color=style[key], linewidth=2.0, label=label)
        ax.set_title({"senavo": "(a) SenAvo-Pri", "naive": "(b) Naive-Pri"}.get(prior, prior))
        ax.set_xlabel("training step (env steps)")
        ax.set_ylabel("success rate (mean action, 100 tasks)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="center right", fontsize=8)
    return fig, axes


def main() -> None:
    """Print the table; save the figure."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--experiment", nargs="+", default=["table1"])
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
