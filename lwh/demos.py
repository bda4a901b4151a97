"""Demonstrations from the priors (SPEC section 5), from the command line: ``generate`` a
set (if not cached), or verify a file and summarise it (``info``); one JSON line on stdout.
The sets themselves (spec, file, cache) are ``lwh.runs.demos``'s.

    python -m lwh.demos generate --prior senavo --transitions 1000000
    python -m lwh.demos info ~/.cache/lwh/demos/<file>.npz
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from lwh.envs.params import PRESETS
from lwh.priors import PRIORS
from lwh.runs.demos import DemoError, DemoSpec, ensure, load


def main(argv: list[str] | None = None) -> None:
    """``python -m lwh.demos generate|info``: one JSON line on stdout."""
    parser = argparse.ArgumentParser(prog="python -m lwh.demos", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="run a prior and store its transitions (if not cached)")
    gen.add_argument("--prior", choices=sorted(PRIORS), required=True)
    gen.add_argument("--transitions", type=int, default=1_000_000)
    gen.add_argument("--sigma-h", type=float, default=0.4)
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--env", choices=sorted(PRESETS), default="paper")
    gen.add_argument("--reward", default="sparse")
    gen.add_argument("--num-envs", type=int, default=64)
    gen.add_argument("--cache", type=Path, default=None, help="cache directory (default: $LWH_DEMO_CACHE)")
    info = sub.add_parser("info", help="verify a demonstration file and summarise it")
    info.add_argument("path", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "generate":
            spec = DemoSpec(
                args.prior, args.sigma_h, env_preset=args.env, reward=args.reward, seed=args.seed,
                transitions=args.transitions, num_envs=args.num_envs,
            )  # fmt: skip
            t0 = time.perf_counter()
            demos, path = ensure(spec, args.cache)
            print(
                json.dumps(
                    {"path": str(path), "seconds": round(time.perf_counter() - t0, 1), **demos.summary()}
                )
            )
        else:
            demos = load(args.path)
            print(
                json.dumps(
                    {"path": str(args.path), "spec": demos.spec.as_dict(), **demos.summary()}, default=str
                )
            )
    except (DemoError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
