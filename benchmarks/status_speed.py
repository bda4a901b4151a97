"""How fast `python -m experiments status fig6` reports Fig. 6's 96 runs.

Builds an sqlite MLflow store with the 96 runs of the fig6 preset as a sweep leaves them
(tags, params, ~30 evaluation and ~700 training points per run; a third of them finished,
a third running with a fresh heartbeat, the rest missing or failed), then times the whole
command (interpreter start-up and imports included) a few times.

    python benchmarks/status_speed.py [--repeats 5] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def build_store(directory: Path) -> str:
    """An sqlite store with fig6's runs; returns its URI."""
    from mlflow.entities import Metric, Param, RunTag
    from mlflow.tracking import MlflowClient

    from experiments.status import load_preset
    from hydra_plugins.lwh_grid_sweeper.grid_sweeper import hydra_parser
    from lwh.sweep import expand

    uri = f"sqlite:///{directory / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("fig6", artifact_location=(directory / "mlruns").as_uri())
    preset = load_preset("fig6")
    cells = expand(preset.subgrids, preset.params, ["+experiment=fig6"], hydra_parser())
    now = time.time()
    for i, cell in enumerate(cells):
        if i % 6 == 5:
            continue  # missing
        tags = {
            "lwh.sweep": "fig6",
            "lwh.variant": "",
            "lwh.cell": cell.label,
            "lwh.sweep_args": json.dumps(["+experiment=fig6"]),
            "lwh.run_key": f"{i:016x}",
        }
        run = client.create_run(exp, run_name=f"lwh-{i}", tags=tags)
        rid = run.info.run_id
        done = i % 3 == 0
        steps = 14_000_000 if done else 7_000_000
        client.log_batch(rid, params=[Param(k, v) for k, v in cell.axes])
        ms = int(now * 1000)
        metrics = [Metric("train/fps", 3000.0, ms, s) for s in range(0, steps, 20_000)]
        metrics += [Metric("eval/success_rate", 0.9, ms, s) for s in range(0, steps + 1, 500_000)]
        metrics += [Metric("eval/best_success_rate", 0.95, ms, s) for s in range(0, steps + 1, 500_000)]
        for j in range(0, len(metrics), 1000):
            client.log_batch(rid, metrics=metrics[j : j + 1000])
        progress = {"steps": steps, "total": 14_000_000, "fps": 3000.0, "time": round(now)}
        client.log_batch(rid, tags=[RunTag("lwh.progress", json.dumps(progress))])
        if done:
            client.set_terminated(rid, "FINISHED")
        elif i % 3 == 1 and i % 2:
            client.set_terminated(rid, "FAILED")
    return uri


def main() -> None:
    """Build the store, time the command, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--keep", type=Path, default=None, help="build the store here and keep it")
    args = parser.parse_args()
    directory = args.keep or Path(tempfile.mkdtemp(prefix="lwh-status-"))
    directory.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    uri = build_store(directory)
    print(f"store with fig6's runs built in {time.perf_counter() - t0:.1f} s: {uri}")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    times, out = [], ""
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "experiments", "status", "fig6", "--tracking-uri", uri],
            cwd=ROOT, env=env, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
        times.append(time.perf_counter() - t0)
    print(out.splitlines()[-1])
    print(
        f"python -m experiments status fig6 (96 cells): median {statistics.median(times):.2f} s, "
        f"min {min(times):.2f} s over {args.repeats} runs (whole command, start-up included)"
    )


if __name__ == "__main__":
    main()
