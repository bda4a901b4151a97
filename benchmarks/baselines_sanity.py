"""Sanity benchmarks of the baselines on standard gymnasium tasks with published scores
(issue 8): each learner must learn where it should, so that its score on the sparse UAV
task means something.

- Pendulum-v1, plain DDPG (DDPGfD with demonstrations off): mean return >= -250 within 50k
  steps (RL Baselines3 Zoo's DDPG: -152 +- 94 at 20k steps).
- Pendulum-v1, A3C (the LwH learner without a prior, at its UAV defaults, 16 envs) at 2e6
  steps, the same mark: as it is, and with ``algo.reward_scale=0.01`` (Pendulum's returns,
  down to about -1600, otherwise dominate the loss of the trunk the value and policy heads
  share; RL Baselines3 Zoo's A2C normalises rewards and scores -163 +- 103 at 1e6 steps).
- MountainCarContinuous-v0 with the scripted prior (push along the velocity): DDPGfD, POfD
  and LwH reach >= 90 (the task's solved mark); DDPG and A3C, without help, do not. The
  prior's own return is measured first.

Every run goes through ``run.py`` (the population launcher: the 3 seeds of a cell train as
one population) into MLflow; the report reads MLflow only::

    python benchmarks/baselines_sanity.py                 # train what is missing, then report
    python benchmarks/baselines_sanity.py --report-only   # the table from MLflow
    python benchmarks/baselines_sanity.py --task pendulum --tracking-uri sqlite:///runs.db
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT = "sanity"
SEEDS = "0,1,2"

#: Pendulum: SB3 Zoo's DDPG uses 1 env, one update per step and 1e4 random steps first;
#: the rest are this platform's DDPG defaults.
PENDULUM = [
    "env=gym", "env.id=Pendulum-v1", "algo=ddpg", "train.total_steps=50000", "train.num_envs=1",
    "algo.updates_per_step=1", "algo.learning_starts=10000", "eval.every=5000", "eval.episodes=20",
    "train.log_every=5000",
]  # fmt: skip
#: Pendulum, A3C: the UAV defaults (16 envs, t_max 20, lr 1e-4, gamma 0.99, entropy 0.01).
PENDULUM_A3C = [
    "env=gym", "env.id=Pendulum-v1", "algo=a3c", "train.total_steps=2000000", "eval.every=50000",
    "eval.episodes=20", "train.log_every=20000",
]  # fmt: skip
#: MountainCar: every learner at its defaults (DDPGfD's update-to-data ratio 1/16, as on the
#: UAV task), 16 envs, 5e5 steps; the on-policy learners (LwH, POfD, A3C) also at 2e6.
MOUNTAINCAR_BASE = [
    "env=gym", "env.id=MountainCarContinuous-v0", "eval.every=25000", "eval.episodes=50",
    "train.log_every=10000",
]  # fmt: skip
MOUNTAINCAR = {
    "ddpgfd": ["algo=ddpgfd", "prior=momentum"],
    "pofd": ["algo=pofd", "prior=momentum"],
    # lambda_1 scaled with the task's success reward (100 here, 1 on the UAV task): the
    # default bonus, 1e-3 * -log D a step, is a hundredth of MountainCar's action cost.
    "pofd (lambda_1=0.1)": ["algo=pofd", "prior=momentum", "algo.lambda_1=0.1"],
    # The same on PPO's clipped surrogate (SPEC section 5's option; Kang et al. used TRPO/PPO):
    # rollouts of 16 x 64 steps, 16 minibatches of 64, 4 epochs.
    "pofd ppo (lambda_1=0.1)": [
        "algo=pofd",
        "prior=momentum",
        "algo.lambda_1=0.1",
        "algo.policy_loss=ppo",
        "algo.t_max=64",
        "algo.minibatches=16",
    ],
    "lwh": ["algo=lwh", "prior=momentum"],
    "ddpg": ["algo=ddpg"],
    "a3c": ["algo=a3c"],
    # The control for POfD on PPO: the same learner and settings without the demonstrations.
    "a3c ppo": ["algo=a3c", "algo.policy_loss=ppo", "algo.t_max=64", "algo.minibatches=16"],
}
LONGER = ("lwh", "pofd (lambda_1=0.1)", "pofd ppo (lambda_1=0.1)", "a3c")
ONLY_LONGER = ("a3c ppo",)
#: (task, algorithm label, env steps) -> overrides.
CELLS = {
    ("Pendulum-v1", "ddpg", 50_000): PENDULUM,
    ("Pendulum-v1", "a3c", 2_000_000): PENDULUM_A3C,
    ("Pendulum-v1", "a3c (reward_scale=0.01)", 2_000_000): [*PENDULUM_A3C, "algo.reward_scale=0.01"],
}
for _name, _extra in MOUNTAINCAR.items():
    _budgets = (500_000, 2_000_000) if _name in LONGER else (500_000,)
    for _steps in (2_000_000,) if _name in ONLY_LONGER else _budgets:
        CELLS[("MountainCarContinuous-v0", _name, _steps)] = [
            *MOUNTAINCAR_BASE,
            *_extra,
            f"train.total_steps={_steps}",
        ]
TARGETS = {"Pendulum-v1": -250.0, "MountainCarContinuous-v0": 90.0}


def prior_return(episodes: int = 100) -> dict[str, float]:
    """The scripted MountainCar prior's own return: its mean action, and sampled at sigma_h 0.4."""
    from lwh.envs.gym_task import GymTask
    from lwh.evaluation import EVAL_SEED, evaluate_gym_policies
    from lwh.priors import make_gym_prior

    task = GymTask("MountainCarContinuous-v0")
    prior = make_gym_prior("momentum", task.id, 0.4)
    rng = np.random.default_rng(0)

    def mean(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        return prior(obs, start)[0]

    def sampled(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        mu, std = prior(obs, start)
        return np.clip(mu + std * rng.standard_normal(mu.shape), -1.0, 1.0)

    out = {}
    for name, policy in (("mean action", mean), ("sampled, sigma_h 0.4", sampled)):
        st = evaluate_gym_policies([policy], task, episodes, EVAL_SEED)[0]
        out[name] = float(st.returns.mean())
        print(f"MountainCar prior, {name}: return {st.returns.mean():.2f} +- {st.returns.std():.2f}, "
              f"success {st.success.mean():.2f} over {episodes} episodes")  # fmt: skip
    return out


def _runs(uri: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(EXPERIMENT)
    if exp is None:
        return client, []
    return client, client.search_runs([exp.experiment_id], max_results=10_000)


def _cell(run) -> tuple[str, str, int]:
    """(task, algorithm label, env steps): runs on PPO, POfD off its default lambda_1 and
    runs with a reward scale are labelled so."""
    p = run.data.params
    label = p.get("algo", "?")
    if p.get("algo.policy_loss") == "ppo":
        label += " ppo"
    if label.startswith("pofd") and p.get("algo.lambda_1") not in (None, "0.001"):
        label += f" (lambda_1={p['algo.lambda_1']})"
    if p.get("algo.reward_scale") not in (None, "1.0"):
        label += f" (reward_scale={p['algo.reward_scale']})"
    return p.get("env.id", "?"), label, int(p.get("train.total_steps", 0))


def train_missing(uri: str, only: str | None) -> None:
    """Run each cell's 3 seeds (one population) unless MLflow already holds them finished."""
    _, runs = _runs(uri)
    done = {_cell(r) for r in runs if r.info.status == "FINISHED"}
    for cell, overrides in CELLS.items():
        if only and only.lower() not in cell[0].lower():
            continue
        finished = sum(1 for r in runs if _cell(r) == cell and r.info.status == "FINISHED")
        if cell in done and finished >= 3:
            print(f"{cell}: {finished} finished runs in MLflow, skipped")
            continue
        cmd = [sys.executable, str(ROOT / "run.py"), "-m", *overrides, f"seed={SEEDS}",
               f"tracking.experiment={EXPERIMENT}", f"tracking.tracking_uri={uri}"]  # fmt: skip
        print("+", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)


def report(uri: str, out: Path | None) -> list[dict[str, object]]:
    """Per cell: final and best evaluation return (mean and per seed), and the target."""
    client, runs = _runs(uri)
    rows = []
    for cell in CELLS:
        mine = [r for r in runs if _cell(r) == cell and r.info.status == "FINISHED"]
        if not mine:
            continue
        finals, bests = [], []
        for r in sorted(mine, key=lambda r: int(r.data.params.get("seed", 0))):
            hist = client.get_metric_history(r.info.run_id, "eval/return")
            values = [m.value for m in sorted(hist, key=lambda m: m.step)]
            finals.append(values[-1])
            bests.append(max(values))
        target = TARGETS[cell[0]]
        rows.append({
            "task": cell[0], "algo": cell[1], "seeds": len(mine), "steps": cell[2],
            "final_mean": round(float(np.mean(finals)), 1),
            "final_per_seed": " ".join(f"{v:.1f}" for v in finals),
            "best_mean": round(float(np.mean(bests)), 1), "target": target,
            "reached": int(np.mean(finals) >= target),
        })  # fmt: skip
    for row in rows:
        print(f"{row['task']:<26} {row['algo']:<20} {row['steps']:>9,} n={row['seeds']}"
              f" final {row['final_mean']:>7} "
              f"({row['final_per_seed']}) best {row['best_mean']:>7} target {row['target']} "
              f"{'reached' if row['reached'] else 'not reached'}")  # fmt: skip
    if out is not None and rows:
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {out}")
    return rows


def main() -> None:
    """Train what is missing, then print (and write) the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracking-uri", default=f"sqlite:///{ROOT / 'mlflow.db'}")
    parser.add_argument("--task", choices=["pendulum", "mountaincar"], default=None)
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "sanity.csv")
    args = parser.parse_args()
    if not args.report_only:
        if args.task in (None, "mountaincar"):
            prior_return()
        train_missing(args.tracking_uri, args.task)
    report(args.tracking_uri, args.out)


if __name__ == "__main__":
    main()
