"""What a worker process's start costs the population launcher: forkserver against spawn.

    python benchmarks/launcher_start.py [--repeat 2]

Runs the smoke preset (6 runs of 6 algorithms and priors: 6 populations, one worker
process each, 2 at a time on a 2-core machine; 4,000 env steps each) once per start method
and repeat, interleaved, each in a fresh ``run.py -m`` with its own MLflow store. Prints the
launcher's own wall time (``multirun summary: ... N s``: from the first worker's start to
the last one's end) and the whole command's, per method, and their ratio.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lwh.machine import machine_tags  # noqa: E402

METHODS = ("forkserver", "spawn")


def one_sweep(method: str, where: Path) -> tuple[float, float]:
    """(launcher seconds, command seconds) of the smoke preset with ``method``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, str(ROOT / "run.py"), "-m", "+experiment=smoke",
         f"hydra.launcher.start_method={method}", f"hydra.sweep.dir={where / 'm'}"],
        cwd=where, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=False,
    )  # fmt: skip
    command_s = time.perf_counter() - t0
    found = re.search(r"multirun summary: 6 jobs, 6 population\(s\), (\d+) s, 0 failed", out.stdout)
    if out.returncode != 0 or found is None:
        raise SystemExit(f"the {method} sweep failed:\n{out.stdout[-3000:]}")
    return float(found.group(1)), command_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=2, help="sweeps per start method (interleaved)")
    args = parser.parse_args()
    tags = machine_tags()
    print(f"machine: {tags['host.machine']}; {tags['host.cpus']} CPUs; Python {platform.python_version()}")
    times: dict[str, list[tuple[float, float]]] = {m: [] for m in METHODS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for method in METHODS:
                where = Path(tmp) / f"{method}{r}"
                where.mkdir()
                times[method].append(one_sweep(method, where))
                launcher_s, command_s = times[method][-1]
                print(f"  {method:10s} #{r}: launcher {launcher_s:.0f} s, command {command_s:.1f} s")
    best = {m: (min(t[0] for t in ts), min(t[1] for t in ts)) for m, ts in times.items()}
    for method, (launcher_s, command_s) in best.items():
        print(f"{method:10s} best of {args.repeat}: launcher {launcher_s:.0f} s, command {command_s:.1f} s")
    print(
        f"spawn / forkserver: launcher {best['spawn'][0] / best['forkserver'][0]:.2f}x, "
        f"command {best['spawn'][1] / best['forkserver'][1]:.2f}x"
    )


if __name__ == "__main__":
    main()
