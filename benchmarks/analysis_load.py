"""How fast the analysis loads a Fig. 6-sized experiment, and rebuilds every artifact from an export.

    python benchmarks/analysis_load.py [--repeat 3] [--client] [--keep DIR]
    python benchmarks/analysis_load.py --store sqlite:////path/to/mlflow.db   # a real fig6 experiment

Builds a synthetic sqlite MLflow store like the fig6 preset's (96 LwH runs: 2 priors x 4 sigma_h
x 4 beta x 3 seeds, 1.4e7 steps; 29 evaluations x 4 eval/* metrics and 700 points x 8 train/*
and loss/* metrics per run, as training logs them; trajectories for the seed-0 runs), then times:

- ``load`` of the experiment from sqlite, every metric and eval/* only (in process);
- the same through MlflowClient (``--client``; the path a tracking server takes);
- ``python -m analysis fig6`` from the store, ``python -m analysis export`` and
  ``python -m analysis all --from <export>`` end to end, each a fresh process (interpreter
  start and imports included).

Targets (the analysis issue): load <= 10 s, ``all`` from an export <= 30 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from analysis.load import load  # noqa: E402
from analysis.synthetic import SynthRun, empty_store, eval_steps, flight, params, write_sql  # noqa: E402
from lwh.machine import cpu_name  # noqa: E402

TRAIN_KEYS = [
    "loss/entropy",
    "loss/policy",
    "loss/value",
    "train/episode_return",
    "train/episodes",
    "train/fps",
    "train/prior_std",
    "train/success_rate",
]
EVAL_KEYS = ["eval/success_rate", "eval/return", "eval/crash_rate", "eval/episode_length"]
BUDGET = 14_000_000


def fig6_runs() -> list[SynthRun]:
    rng = np.random.default_rng(0)
    steps = eval_steps(BUDGET, 500_000)  # 29 evaluations
    train_steps = [20_000 * (k + 1) for k in range(BUDGET // 20_000)]  # 700 points
    runs = []
    for prior in ("senavo", "naive"):
        for sigma in (0.2, 0.3, 0.4, 0.5):
            for beta in (5e-6, 1e-5, 5e-5, 1e-4):
                for seed in (0, 1, 2):
                    p = params("lwh", prior, seed, sigma_h=sigma, beta=beta, budget=BUDGET, eval_episodes=100)
                    rise = 1.0 / (1.0 + np.exp(-(np.arange(len(steps)) - 6 - 20 * beta / 1e-4)))
                    success = np.clip(rise + rng.normal(0, 0.03, len(steps)), 0, 1).round(2)
                    metrics = {
                        "eval/success_rate": list(zip(steps, success, strict=True)),
                        "eval/return": list(zip(steps, success, strict=True)),
                        "eval/crash_rate": list(zip(steps, 1 - success, strict=True)),
                        "eval/episode_length": list(zip(steps, 300 - 200 * success, strict=True)),
                    }
                    for key in TRAIN_KEYS:
                        metrics[key] = list(zip(train_steps, rng.random(len(train_steps)), strict=True))
                    traj = None
                    if seed == 0 and sigma == 0.4 and beta == 5e-5:
                        traj = {f"episode_{k}": flight(p, k) for k in range(4)}
                        traj["success"] = np.ones(4, dtype=bool)
                    name = f"lwh-{prior}-s{sigma}-b{beta}-seed{seed}"
                    runs.append(SynthRun("fig6", p, metrics=metrics, trajectories=traj, name=name))
    return runs


def cpu() -> str:
    """The CPU with its family and model (``lwh.machine.cpu_name``)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    return cpu_name(text, platform.processor() or platform.machine())


def timed(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(
        cmd, check=True, cwd=ROOT, capture_output=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=3, help="timings: the best of this many")
    parser.add_argument("--client", action="store_true", help="also time the MlflowClient path")
    parser.add_argument("--keep", type=Path, help="build the store here and keep it")
    parser.add_argument(
        "--store",
        help="time a real store's fig6 experiment instead of a synthetic one (a tracking URI, "
        "e.g. sqlite:////path/mlflow.db; copy a store that runs write to first)",
    )
    args = parser.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="analysis_load_"))
    work.mkdir(parents=True, exist_ok=True)
    db = work / "mlflow.db"
    t0 = time.perf_counter()
    if args.store:
        uri, where = args.store, args.store
    else:
        if not db.is_file():
            empty_store(db, Path(tempfile.gettempdir()) / "analysis_mlflow_cache")
            write_sql(db, fig6_runs(), work / "artifacts")
        uri, where = f"sqlite:///{db}", f"synthetic, built in {time.perf_counter() - t0:.1f} s at {db}"
    rows = []
    t_all, ds = timed(lambda: load(uri, ["fig6"]), args.repeat)
    rows.append(("load, every metric (sqlite)", t_all, f"{len(ds.runs)} runs, {len(ds.metrics):,} points"))
    t_eval, ds_eval = timed(lambda: load(uri, ["fig6"], metrics=["eval/"]), args.repeat)
    rows.append(("load, eval/* only (sqlite)", t_eval, f"{len(ds_eval.metrics):,} points"))
    if args.client:
        t_client, ds_c = timed(lambda: load(uri, ["fig6"], via="client"), 1)
        rows.append(("load, every metric (MlflowClient)", t_client, f"{len(ds_c.metrics):,} points"))
    export = work / "fig6.zip"
    py = [sys.executable, "-m", "analysis"]
    t_fig6 = min(
        run([*py, "fig6", "--tracking-uri", uri, "--out", str(work / "fig6_store")])
        for _ in range(args.repeat)
    )
    rows.append(("python -m analysis fig6 from the store (fresh process)", t_fig6, "png and pdf"))
    t_export = run([*py, "export", "--tracking-uri", uri, "--experiment", "fig6", "--out", str(export)])
    rows.append(
        ("python -m analysis export (fresh process)", t_export, f"{export.stat().st_size / 1024:.0f} KiB")
    )
    times = [
        run([*py, "all", "--from", str(export), "--experiment", "fig6", "--out", str(work / f"report{i}")])
        for i in range(args.repeat)
    ]
    made = sorted(p.name for p in (work / "report0").glob("*.png"))
    rows.append(("python -m analysis all --from export (fresh process)", min(times), ", ".join(made)))
    print(f"machine: {cpu()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end; "
          f"store: {where}")  # fmt: skip
    print("\n| step | seconds (best of runs) | |\n|---|---:|---|")
    for name, secs, what in rows:
        print(f"| {name} | {secs:.2f} | {what} |")


if __name__ == "__main__":
    main()
