"""Whether a seed's training is bit-identical across runs, and across the CPU kernels that
numpy's OpenBLAS and torch pick.

    python benchmarks/kernel_determinism.py [--steps 20000] [--variant NAME:VAR=VALUE ...]

Trains the default LwH run (SenAvo-Pri) for ``--steps`` env steps without tracking (20
evaluation episodes, not the runs' 100), each in a fresh process: twice as this machine
runs it, then once per variant, a setting of the environment that makes a library take
other kernels, as another CPU would. By default:

- ``openblas-sandybridge``: ``OPENBLAS_CORETYPE=Sandybridge``. The network's forward and
  backward passes are numpy matrix products (``lwh/algos/actor_critic.py``), which numpy's
  bundled OpenBLAS runs with kernels it picks by CPU (``threadpoolctl``'s ``architecture``:
  Haswell on a Zen 3 EPYC; an AVX-512 CPU gets others). Sandybridge's have no FMA.
- ``torch-scalar``: ``ATEN_CPU_CAPABILITY=default``. torch runs only the fused Adam step,
  elementwise; this takes its scalar path instead of its vector one (which round
  differently: docs/training.md). AVX2 and AVX-512 both take the vector path.

The final checkpoints are compared tensor by tensor, the network's weights apart.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = ["openblas-sandybridge:OPENBLAS_CORETYPE=Sandybridge", "torch-scalar:ATEN_CPU_CAPABILITY=default"]
#: Where the network's weights sit in a checkpoint.
WEIGHTS = "/state/runner/net/flat/__ndarray__"
_LIBRARY_ENV = ("OPENBLAS_CORETYPE", "ATEN_CPU_CAPABILITY", "NPY_DISABLE_CPU_FEATURES")


def _tensors(x: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in _tensors(val, f"{prefix}/{key}").items()}
    if isinstance(x, (list, tuple)):
        return {k: v for i, val in enumerate(x) for k, v in _tensors(val, f"{prefix}/{i}").items()}
    return {prefix: x} if torch.is_tensor(x) else {}


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    """``NAME:VAR=VALUE[,VAR=VALUE]`` -> (NAME, {VAR: VALUE})."""
    name, sep, settings = text.partition(":")
    pairs = [s.partition("=") for s in settings.split(",") if s]
    if not sep or not name or not pairs or any(not eq or not var for var, eq, _ in pairs):
        raise SystemExit(f"error: --variant {text!r}: expected NAME:VAR=VALUE[,VAR=VALUE]")
    return name, {var: value for var, _, value in pairs}


def train(
    steps: int, env_vars: dict[str, str], out: Path
) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """One run in a fresh process with ``env_vars`` set (none: the machine's own kernels)."""
    env = {k: v for k, v in os.environ.items() if k not in _LIBRARY_ENV}
    env.update(env_vars)
    cmd = [
        sys.executable,
        str(ROOT / "run.py"),
        "tracking=none",
        f"train.total_steps={steps}",
        f"train.log_every={max(steps // 4, 1)}",
        f"eval.every={max(steps // 2, 1)}",
        "eval.episodes=20",
        f"hydra.run.dir={out}",
    ]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True)
    state = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    return _tensors(state), json.loads((out / "result.json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--variant", action="append", default=None, metavar="NAME:VAR=VALUE")
    args = parser.parse_args()
    variants = [parse_variant(v) for v in (args.variant or VARIANTS)]
    sys.path.insert(0, str(ROOT))
    from lwh.machine import blas_kernels

    blas = blas_kernels()
    print(
        f"this machine: {blas}; torch {torch.__version__}, kernels {torch.backends.cpu.get_cpu_capability()}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(name, settings, *train(args.steps, settings, Path(tmp) / f"{i}")) for i, (name, settings) in
                enumerate([("native", {}), ("native", {}), *variants])]  # fmt: skip
    ref = runs[0][2]
    keys = sorted(k for k, v in ref.items() if v.is_floating_point())
    print(f"{args.steps:,} env steps, {len(keys)} float tensors in the checkpoint\n")
    print(
        "| run | setting | bit-identical to run 0 | weights: max abs difference | other tensors that differ "
        "| final eval success | mean episode length |"
    )
    print("|---|---|---|---:|---:|---:|---:|")
    for i, (name, settings, state, result) in enumerate(runs):
        differ = [k for k in keys if not torch.equal(ref[k], state[k])]
        weights = (ref[WEIGHTS] - state[WEIGHTS]).abs().max().item()
        setting = ", ".join(f"`{k}={v}`" for k, v in settings.items()) or "as the machine runs it"
        print(
            f"| {i} | {name}: {setting} | {'yes' if not differ else 'no'} | {weights:.3g} | "
            f"{len([k for k in differ if k != WEIGHTS])} of {len(keys) - 1} | "
            f"{result['eval/success_rate']:.2f} | {result['eval/episode_length']:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
