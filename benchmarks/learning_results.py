"""Learning benchmark results: final success rates (Table I) and curves (Fig. 4).

    python benchmarks/learning_results.py --experiment table1 [--tracking-uri sqlite:///mlflow.db]
        [--export docs/results/table1.csv] [--figure docs/figures/fig4.png]
    python benchmarks/learning_results.py --csv docs/results/table1.csv     # without the store
    ... --final-episodes 1000     # also each run's final checkpoint on 1000 tasks (lwh.evaluation)

Load (MLflow or an exported CSV -> one tidy row per evaluation) -> compute (per algorithm,
prior, update and budget: final success per seed, mean curves) -> plot (one panel per
prior, one curve per configuration). The CSV keeps the results when the store is gone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

#: Table I; POfD's entries are its best during training (the paper's "max").
PAPER_TABLE_I = {
    ("lwh", "senavo"): 0.97,
    ("lwh", "naive"): 0.96,
    ("pofd", "senavo"): 0.76,
    ("pofd", "naive"): 0.41,
    ("ddpgfd", "senavo"): 0.00,
    ("ddpgfd", "naive"): 0.00,
    ("a3c", "none"): 0.00,
}
#: Columns that identify a configuration (rows of the table, curves of the figure).
CONFIG = ["algo", "prior", "update", "steps_per_rollout", "budget"]
COLUMNS = ["run_id", *CONFIG, "seed", "step", "success", "wall_s", "git_commit", "run_dir", "status"]


def _steps_per_rollout(params: dict[str, str]) -> str:
    """Optimizer steps per rollout of J segments: J (A3C's count) unless minibatches is set."""
    if "algo.minibatches" not in params:  # not an on-policy learner (DDPGfD)
        return "-"
    mb = params["algo.minibatches"]
    return params["train.num_envs"] if mb in ("None", "") else mb


def load_mlflow(tracking_uri: str, experiments: list[str], running: bool = False) -> pd.DataFrame:
    """One row per evaluation of every FINISHED run of ``experiments`` (and of the RUNNING
    ones with ``running``: their curves so far)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    rows = []
    for name in experiments:
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise SystemExit(f"no MLflow experiment named {name!r} in {tracking_uri}")
        statuses = ("FINISHED", "RUNNING") if running else ("FINISHED",)
        for run in client.search_runs([exp.experiment_id], max_results=50_000):
            if run.info.status not in statuses:
                continue
            p = run.data.params
            base = {
                "run_id": run.info.run_id,
                "algo": p["algo"],
                "prior": p["prior"],
                "update": p.get("algo.update", "-"),
                "steps_per_rollout": _steps_per_rollout(p),
                "budget": int(p["train.total_steps"]),
                "status": run.info.status,
                "seed": int(p["seed"]),
                "wall_s": ((run.info.end_time or int(time.time() * 1000)) - run.info.start_time) / 1000.0,
                "git_commit": run.data.tags.get("git.commit", "unknown")[:12],
                "run_dir": run.data.tags.get("run_dir", ""),
            }
            for m in client.get_metric_history(run.info.run_id, "eval/success_rate"):
                rows.append({**base, "step": int(m.step), "success": float(m.value)})
    return pd.DataFrame(rows, columns=COLUMNS).sort_values([*CONFIG, "seed", "step"], ignore_index=True)


def load_csv(paths: list[Path]) -> pd.DataFrame:
    """Rows exported by ``--export``."""
    frame = pd.concat([pd.read_csv(p, dtype={"steps_per_rollout": str}) for p in paths], ignore_index=True)
    if "status" not in frame:  # exported before runs in progress could be
        frame["status"] = "FINISHED"
    return frame[COLUMNS].sort_values([*CONFIG, "seed", "step"], ignore_index=True)


def evaluate_final(frame: pd.DataFrame, episodes: int) -> pd.DataFrame:
    """The final policy of every run (its last checkpoint, from the ``run_dir`` tag) on
    ``episodes`` tasks: one row per run with ``final_success`` and its 95% interval."""
    from lwh.evaluation import load_run_policy
    from lwh.rollout import run_episodes

    rows = []
    for run_id, group in frame.groupby("run_id"):
        policy, s, steps = load_run_policy(group["run_dir"].iloc[0])
        stats = run_episodes(
            policy, s.params, episodes, s.eval_seed, reward=s.reward, num_envs=min(episodes, 500)
        )
        low, high = stats.summary()["success_ci95"]
        rows.append(
            {"run_id": run_id, "final_episodes": episodes, "final_success": float(stats.success.mean()),
             "final_low": low, "final_high": high, "final_steps": steps}
        )  # fmt: skip
    return pd.DataFrame(rows)


def compute(frame: pd.DataFrame, finals: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per configuration: seeds; per seed the final evaluation, the mean of the last five,
    the best, the final policy on more tasks (``finals``, if given) and the wall time.

    Returns one row per configuration with array-valued columns of shape (S,).
    """
    final_of = {} if finals is None else dict(zip(finals["run_id"], finals["final_success"], strict=True))
    out = []
    for key, group in frame.groupby(CONFIG, sort=True):
        runs = sorted(
            (
                int(g["seed"].iloc[0]),
                g.sort_values("step")["success"].to_numpy(),
                float(g["wall_s"].iloc[0]),
                run_id,
            )
            for run_id, g in group.groupby("run_id")
        )
        out.append(
            {
                **dict(zip(CONFIG, key, strict=True)),
                "seeds": [r[0] for r in runs],
                "final": np.array([r[1][-1] for r in runs]),
                "last5": np.array([r[1][-5:].mean() for r in runs]),
                "best": np.array([r[1].max() for r in runs]),
                "final_many": np.array([final_of.get(r[3], np.nan) for r in runs]),
                "wall_s": np.array([r[2] for r in runs]),
            }
        )
    return pd.DataFrame(out)


def curves(frame: pd.DataFrame) -> dict[tuple, tuple[np.ndarray, np.ndarray]]:
    """Per configuration: evaluation steps (E,) and success (S, E), seeds in order."""
    result = {}
    for key, group in frame.groupby(CONFIG, sort=True):
        table = group.pivot_table(index="seed", columns="step", values="success").dropna(axis=1)
        result[key] = (table.columns.to_numpy(), table.to_numpy())
    return result


def table(results: pd.DataFrame) -> str:
    """A markdown table of final success rates beside the paper's Table I."""
    lines = [
        "| algorithm | prior | update | optimizer steps per rollout | steps | seeds | final success, mean "
        "| per seed | final policy on more tasks, per seed | mean of the last 5 evaluations | best (mean) "
        "| paper | wall time per run |",
        "|---|---|---|---:|---:|---|---:|---|---|---:|---:|---:|---:|",
    ]
    for r in results.itertuples():
        paper = PAPER_TABLE_I.get((r.algo, r.prior)) if r.budget == 14_000_000 else None
        per_seed = ", ".join(f"{v:.2f}" for v in r.final)
        many = ", ".join("" if np.isnan(v) else f"{v:.3f}" for v in r.final_many)
        lines.append(
            f"| {r.algo} | {r.prior} | {r.update} | {r.steps_per_rollout} | {r.budget:.1e} "
            f"| {', '.join(map(str, r.seeds))} | {r.final.mean():.3f} | {per_seed} | {many} "
            f"| {r.last5.mean():.3f} | {r.best.mean():.3f} "
            f"| {'' if paper is None else f'{paper:.2f}'} | {r.wall_s.mean() / 60:.1f} min |"
        )
    return "\n".join(lines)


def plot(frame: pd.DataFrame) -> tuple[plt.Figure, np.ndarray]:
    """Fig. 4: success vs env steps, one panel per prior (prior-free A3C in each); thin
    lines are seeds, thick lines their mean."""
    data = curves(frame)
    priors = [p for p in ("senavo", "naive") if any(k[1] == p for k in data)] or ["none"]
    fig, axes = plt.subplots(
        1, len(priors), figsize=(6 * len(priors), 4.2), squeeze=False, constrained_layout=True
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4
    style = {key: colors[i] for i, key in enumerate(data)}
    for ax, prior in zip(axes[0], priors, strict=True):
        for key, (steps, success) in data.items():
            algo, p, update, per_rollout, budget = key
            if p not in (prior, "none"):
                continue
            label = (
                f"{algo.upper()}, {update}, {per_rollout} steps/rollout, "
                f"{budget / 1e6:g}M ({len(success)} seeds)"
            )
            for curve in success:
                ax.plot(steps, curve, color=style[key], alpha=0.35, linewidth=0.8)
            ax.plot(steps, success.mean(axis=0), color=style[key], linewidth=2.0, label=label)
        ax.set_title({"senavo": "(a) SenAvo-Pri", "naive": "(b) Naive-Pri"}.get(prior, prior))
        ax.set_xlabel("training step (env steps)")
        ax.set_ylabel("success rate (mean action, 100 tasks)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="center right", fontsize=7)
    return fig, axes


def main() -> None:
    """Print the table; export and plot on request."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--experiment", nargs="+", default=["table1"])
    parser.add_argument("--tracking-uri", default="sqlite:///mlflow.db")
    parser.add_argument("--csv", nargs="+", type=Path, help="load exported rows instead of MLflow")
    parser.add_argument("--export", type=Path, help="write the tidy rows to this CSV")
    parser.add_argument("--figure", type=Path, help="save Fig. 4 here")
    parser.add_argument("--algo", nargs="+", help="only these algorithms")
    parser.add_argument(
        "--running", action="store_true", help="also runs still training (their curves so far)"
    )
    parser.add_argument(
        "--final-episodes",
        type=int,
        default=0,
        help="also evaluate each run's final checkpoint on this many tasks",
    )
    args = parser.parse_args()
    frame = load_csv(args.csv) if args.csv else load_mlflow(args.tracking_uri, args.experiment, args.running)
    if args.algo:
        frame = frame[frame["algo"].isin(args.algo)].reset_index(drop=True)
    if frame.empty:
        raise SystemExit("no finished runs found")
    finals = None
    if args.final_episodes:
        finals = evaluate_final(frame, args.final_episodes)
    elif args.csv:
        found = [p.with_name(p.stem + "_final.csv") for p in args.csv]
        found = [p for p in found if p.is_file()]
        finals = pd.concat([pd.read_csv(p) for p in found], ignore_index=True) if found else None
    if args.export:
        args.export.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(args.export, index=False)
        print(f"rows: {args.export}")
        if finals is not None:
            finals.to_csv(args.export.with_name(args.export.stem + "_final.csv"), index=False)
    print(table(compute(frame, finals)))
    if args.figure:
        fig, _ = plot(frame)
        fig.savefig(args.figure, dpi=110)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
