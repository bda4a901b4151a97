"""``python -m lwh.demo`` (``make demo``): a few minutes of LwH that end with a learned policy.

Trains LwH with SenAvo-Pri for 3e6 env steps with the paper's settings otherwise, evaluates
it on the 100 evaluation tasks, and prints the final success rate, the run directory with its
trajectory plots, and the command that opens the runs in MLflow's UI. Its expected duration
is measured once (``MEASURED_MINUTES``) and scaled to the budget asked for. It starts by
saying its budget and expected duration; the training progress line below it gives the ETA
(redrawn on a terminal, every 10 s in a pipe).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from hydra import compose, initialize_config_dir  # noqa: E402

from lwh.config import register_configs  # noqa: E402

#: The demo's setting: seed 0 of LwH + SenAvo-Pri reaches most tasks by 3e6 steps.
DEMO_OVERRIDES = ["algo=lwh", "prior=senavo", "seed=0", "tracking.experiment=demo"]
CONF = Path(__file__).resolve().parents[2] / "conf"
#: The default budget, and its measured wall time in minutes (one core each) on the fastest and
#: the slowest machine kind seen: ``expected_minutes`` scales these to another budget.
DEMO_STEPS = 3_000_000
MEASURED_MINUTES = {"AMD EPYC family 25": 3.0, "AMD EPYC family 23": 10.8}


def expected_minutes(steps: int) -> tuple[float, float]:
    """The expected wall time of a ``steps``-step demo, in minutes, on the fastest and the
    slowest machine kind measured (``MEASURED_MINUTES``, scaled linearly from ``DEMO_STEPS``)."""
    if steps < 1:
        raise ValueError(f"steps={steps} must be >= 1")
    scale = steps / DEMO_STEPS
    return min(MEASURED_MINUTES.values()) * scale, max(MEASURED_MINUTES.values()) * scale


def start_line(steps: int) -> str:
    """What the demo says first: its setting, budget and expected duration."""
    fast, slow = expected_minutes(steps)
    (fast_cpu, _), (slow_cpu, _) = sorted(MEASURED_MINUTES.items(), key=lambda kv: kv[1])
    return (
        f"demo: LwH + SenAvo-Pri for {steps:,} env steps; expected {fast:.1f} min "
        f"({fast_cpu}) to {slow:.1f} min ({slow_cpu}); the progress line below gives the ETA"
    )


def main(argv: list[str] | None = None) -> int:
    """Train, then print where everything is; exit 0 if the policy learned (success >= 0.5)."""
    parser = argparse.ArgumentParser(prog="python -m lwh.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="env steps (default 3e6)")
    parser.add_argument("--out", default="outputs/demo", help="parent of the run directory")
    parser.add_argument("overrides", nargs="*", help="more config overrides, as for run.py")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps={args.steps} must be >= 1")
    from lwh.tracking.uri import resolve_tracking_uri
    from lwh.train import train

    register_configs()
    overrides = [*DEMO_OVERRIDES, f"train.total_steps={args.steps}", *args.overrides]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    run_dir = Path(args.out) / time.strftime("%Y-%m-%d_%H-%M-%S")
    launch = Path.cwd()
    print(start_line(args.steps), flush=True)
    print(f"demo: {' '.join(overrides)} -> {run_dir}", flush=True)
    t0 = time.perf_counter()
    result = train(cfg, run_dir=run_dir, launch_dir=launch, overrides=overrides)
    minutes = (time.perf_counter() - t0) / 60
    success = result["eval/success_rate"]
    plots = sorted(p.name for p in run_dir.glob("trajectory_*.png"))
    uri = resolve_tracking_uri(cfg.tracking.tracking_uri, launch)
    print()
    print(f"final success: {success:.2f} on {cfg.eval.episodes} evaluation tasks ({minutes:.1f} min)")
    print(f"run directory: {run_dir.resolve()}  (trajectory plots: {', '.join(plots)})")
    print(f"browse the runs: mlflow ui --backend-store-uri {uri}")
    if success < 0.5:
        print(
            f"this run did not learn within {args.steps:,} steps (success {success:.2f}); the paper's "
            "budget is 1.4e7: python run.py algo=lwh prior=senavo"
        )
        return 1
    return 0
