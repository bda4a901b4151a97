"""The two on-policy learners side by side in one process: iterations of LwH + SenAvo-Pri
(env=paper, J = 16, seeds 0..K-1) with ``algo.learner=handwritten`` and ``autograd``
(compiled), timed in alternating blocks so that both see the same machine.

    python benchmarks/learner_ab.py [--members 1,8] [--updates sequential,a3c] [--rounds 10]

For each row it prints the autograd learner's compile time (its first iterations less the
others), each learner's milliseconds an iteration split into collection (acting, the
simulator and the prior), acting alone and the update, and the speed ratio
autograd / handwritten. No evaluation, tracking or start-up: ``learner_vs_builds.py`` times
real ``run.py`` populations.
"""

from __future__ import annotations

import argparse
import collections
import time
from collections.abc import Callable
from typing import Any

import torch

from lwh.algos import lwh as lwh_module  # the runner calls the hand-derived update by this name
from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.envs import make_params
from lwh.priors import NaiveLegs
from lwh.runs.context import RunContext

LEARNERS = ("handwritten", "autograd")


def _timed(owner: Any, attr: str, totals: dict[str, float], key: str) -> None:
    """Wrap ``owner.attr`` so that its calls add their seconds to ``totals[key]``."""
    fn: Callable[..., Any] = getattr(owner, attr)

    def call(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[key] += time.perf_counter() - t

    setattr(owner, attr, call)


def row(members: int, update: str, rounds: int, block: int = 10) -> None:
    """One (K, update) row."""
    ctxs = [
        RunContext(make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, s)
        for s in range(members)
    ]
    runs = {name: LwHRunner(LwHConfig(update=update, learner=name), ctxs) for name in LEARNERS}
    first = time.perf_counter()
    runs["autograd"].iterate()
    first = time.perf_counter() - first
    for run in runs.values():
        for _ in range(5):
            run.iterate()
    later = time.perf_counter()
    runs["autograd"].iterate()
    compile_s = first - (time.perf_counter() - later)
    totals: dict[str, float] = collections.defaultdict(float)
    for name, run in runs.items():
        _timed(run, "iterate", totals, f"{name} iteration")
        _timed(run.collector, "collect", totals, f"{name} collection")
        _timed(run.actor, "forward", totals, f"{name} acting")
        if run.learner is not None:
            _timed(run.learner, "update", totals, f"{name} update")
    # The hand-derived learner's update is a module function: time it there, for its runner only.
    hand_update = lwh_module.update

    def update_hand(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return hand_update(*args, **kwargs)
        finally:
            totals["handwritten update"] += time.perf_counter() - t

    lwh_module.update = update_hand
    try:
        for i in range(rounds):
            for name in LEARNERS if i % 2 else LEARNERS[::-1]:
                for _ in range(block):
                    runs[name].iterate()
    finally:
        lwh_module.update = hand_update
    n = rounds * block
    for name in LEARNERS:
        parts = ", ".join(
            f"{part} {totals[f'{name} {part}'] / n * 1e3:.2f}" for part in ("collection", "acting", "update")
        )
        total = totals[f"{name} iteration"] / n * 1e3
        print(f"K={members} {update} {name}: {total:.2f} ms/iteration ({parts})")
    speed = totals["handwritten iteration"] / totals["autograd iteration"]
    print(f"K={members} {update}: autograd / handwritten {speed:.3f}; compile {compile_s:.1f} s", flush=True)


def main() -> None:
    """Print each row."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", default="1,8", help="population sizes K")
    parser.add_argument("--updates", default="sequential,a3c", help="algo.update values")
    parser.add_argument("--rounds", type=int, default=10, help="alternating blocks of 10 iterations")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for k in (int(x) for x in args.members.split(",")):
        for update in args.updates.split(","):
            row(k, update, args.rounds)


if __name__ == "__main__":
    main()
