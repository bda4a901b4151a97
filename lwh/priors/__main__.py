"""``python -m lwh.priors evaluate``: success rate of a prior policy on random tasks.

Prints progress on stderr and ends with one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from lwh.envs.params import PRESETS, make_params
from lwh.priors.rules import PRIORS, NaiveLegs, make_prior
from lwh.progress import ProgressLine
from lwh.runs.rollout import run_episodes


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m lwh.priors", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="run a prior for N episodes and report outcome rates")
    ev.add_argument("--prior", choices=sorted(PRIORS), required=True)
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--sigma-h", type=float, default=0.4, help="standard deviation of the prior")
    ev.add_argument("--sigma-is-variance", action="store_true", help="read --sigma-h as a variance")
    ev.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    ev.add_argument("--reward", default="sparse")
    ev.add_argument("--mean-action", action="store_true", help="act with the mean, no noise")
    ev.add_argument("--num-envs", type=int, default=256)
    ev.add_argument(
        "--naive-released",
        action="store_true",
        help="Naive-Pri as in the released code (east-west leg first, no per-episode reset, 3000 m map)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.num_envs < 1:
        parser.error(f"--num-envs must be >= 1, got {args.num_envs}")
    try:
        params = make_params(args.preset)
        legs = NaiveLegs.released() if args.naive_released else None
        prior = make_prior(args.prior, params, args.sigma_h, args.sigma_is_variance, legs)
    except ValueError as err:
        parser.error(str(err))
    # The action noise has its own stream, apart from the task streams (seed + i).
    noise = np.random.default_rng(np.random.SeedSequence(args.seed, spawn_key=(1,)))

    def policy(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        mean, std = prior(obs, start)
        return mean if args.mean_action else mean + std * noise.standard_normal(mean.shape)

    line = ProgressLine(f"{args.prior} sigma_h={args.sigma_h}", total=args.episodes, unit="episodes")
    t0 = time.perf_counter()
    stats = run_episodes(
        policy,
        params,
        args.episodes,
        args.seed,
        reward=args.reward,
        num_envs=args.num_envs,
        progress=lambda done, total, succ: line.update(done, f"success {succ / max(done, 1):.3f}"),
    )
    line.close()
    result = {
        "prior": args.prior,
        "preset": args.preset,
        "sigma_h": args.sigma_h,
        "sigma_is_variance": args.sigma_is_variance,
        "mean_action": args.mean_action,
        "naive_released": args.naive_released,
        "seed": args.seed,
        **stats.summary(),
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
