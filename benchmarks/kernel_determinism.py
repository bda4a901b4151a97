"""Whether a seed's training is bit-identical across runs, and across torch's CPU kernels.

    python benchmarks/kernel_determinism.py [--steps 20000] [--capabilities native default]

Trains the default LwH run (SenAvo-Pri) for ``--steps`` env steps without tracking, twice on
this machine's own kernels and once per other ``ATEN_CPU_CAPABILITY`` asked for (``default``:
no vector kernels; ``avx2``; ``avx512`` where the CPU has it), each in a fresh process, and
compares the final checkpoints tensor by tensor. Two machines whose torch picks different
kernels (``torch.backends.cpu.get_cpu_capability()``; a run's ``host.machine`` tag ends with
it) train the same seed as two of these capabilities do: to the same distribution, not the
same bits.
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


def _tensors(x: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in _tensors(val, f"{prefix}/{key}").items()}
    if isinstance(x, (list, tuple)):
        return {k: v for i, val in enumerate(x) for k, v in _tensors(val, f"{prefix}/{i}").items()}
    return {prefix: x} if torch.is_tensor(x) else {}


def train(steps: int, capability: str, out: Path) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """One run in a fresh process under ``capability`` ("native": torch's own choice)."""
    env = dict(os.environ)
    env.pop("ATEN_CPU_CAPABILITY", None)
    if capability != "native":
        env["ATEN_CPU_CAPABILITY"] = capability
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
    state = torch.load(out / "checkpoints" / "last.pt", weights_only=False)
    return _tensors(state), json.loads((out / "result.json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--capabilities", nargs="+", default=["native", "default"])
    args = parser.parse_args()
    print(f"this machine: torch {torch.__version__}, kernels {torch.backends.cpu.get_cpu_capability()}")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [("native", *train(args.steps, "native", Path(tmp) / "native_0"))]
        for i, cap in enumerate(args.capabilities):
            runs.append((cap, *train(args.steps, cap, Path(tmp) / f"{cap}_{i + 1}")))
    ref = runs[0][1]
    keys = sorted(k for k, v in ref.items() if v.is_floating_point())
    print(f"{args.steps:,} env steps, {len(keys)} float tensors in the checkpoint\n")
    print(
        "| run | kernels | bit-identical to run 0 | tensors that differ | max abs difference "
        "| final eval success | mean episode length |"
    )
    print("|---|---|---|---:|---:|---:|---:|")
    for i, (name, state, result) in enumerate(runs):
        differ = [k for k in keys if not torch.equal(ref[k], state[k])]
        worst = max(((ref[k] - state[k]).abs().max().item() for k in differ), default=0.0)
        same = "yes" if not differ else "no"
        print(
            f"| {i} | {name} | {same} | {len(differ)} | {worst:.3g} | "
            f"{result['eval/success_rate']:.2f} | {result['eval/episode_length']:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
