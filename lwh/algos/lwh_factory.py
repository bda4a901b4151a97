"""LwH's (and A3C's) factory: the synchronous runner or the asynchronous one.

Its own module so that ``lwh_async`` may build on ``lwh`` (config, loss, batch layout)
without ``lwh`` importing it back.
"""

from __future__ import annotations

from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.algos.lwh_async import AsyncLwHRunner
from lwh.algos.registry import Lockstep, Runner
from lwh.runs.context import RunContext


def make_runner(cfg: LwHConfig, ctxs: list[RunContext]) -> Runner:
    """The synchronous runner (any number of members, batched), or for ``algo.runner=async``
    one async runner per member (J worker processes each), stepped in :class:`Lockstep`."""
    if cfg.runner == "async":
        return Lockstep([AsyncLwHRunner(cfg, ctx) for ctx in ctxs])
    return LwHRunner(cfg, ctxs)


#: What ``lwh.config.validate`` calls on a factory before anything is written: the runner
#: class's (a registered runner class, a plugin's, has its own by inheritance).
make_runner.check_learning_rule = LwHRunner.check_learning_rule  # type: ignore[attr-defined]
