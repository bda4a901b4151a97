"""The training loop: iterate the runner until the budget is spent, calling hooks.

Everything done on a schedule (evaluate, log, heartbeat, checkpoint, progress), the removal of
members that went non-finite and the end of the run (final evaluation, artifacts, result
files) is a :class:`Hook`; the loop knows only the :class:`~lwh.algos.Runner` protocol and
the hooks, in the manner of SB3's callbacks. The hooks of a run are made by
:func:`lwh.train.hooks.standard_hooks`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from lwh.algos import Runner
from lwh.config import Settings
from lwh.progress import ProgressLine
from lwh.train.jobs import Member


@dataclass
class LoopState:
    """What the loop and its hooks share.

    Attributes:
        members: the members still training; runner member k is ``members[k]``.
        due: the env step at which each schedule (``log``, ``eval``, ``checkpoint``) is next
            due (restored from a checkpoint on resume).
        out: the last iteration's update metrics, one dict per member.
        logged: whether the metrics were logged this iteration (the heartbeat goes with them).
        evaluated: the evaluation metrics of this iteration, if one was due.
    """

    members: list[Member]
    runner: Runner
    s: Settings
    due: dict[str, int]
    progress: ProgressLine
    out: list[dict[str, float]] = field(default_factory=list)
    logged: bool = False
    last_eval: str = ""
    #: This iteration's evaluation, one metrics dict per member, at step ``evaluated_at``
    #: (None: no evaluation this iteration).
    evaluated: list[dict[str, float]] | None = None
    evaluated_at: int = 0
    t_start: float = field(default_factory=time.perf_counter)
    steps_start: int = 0

    @property
    def steps(self) -> int:
        """Env steps of each member so far."""
        return self.runner.global_steps

    @property
    def next_points(self) -> tuple[int, int, int]:
        """The schedules as a checkpoint keeps them: (log, eval, checkpoint)."""
        return self.due["log"], self.due["eval"], self.due["checkpoint"]


class Hook:
    """Called by :func:`train_loop`; every method is optional."""

    def on_start(self, st: LoopState) -> None:
        """Before the first iteration."""

    def before_iteration(self, st: LoopState) -> None:
        """Before each collect-and-update."""

    def after_iteration(self, st: LoopState) -> None:
        """After each collect-and-update (``st.out`` holds its metrics)."""

    def on_end(self, st: LoopState) -> None:
        """After the last iteration, when the budget is spent or no member is left."""


def train_loop(st: LoopState, hooks: list[Hook]) -> None:
    """Train until every member has ``st.s.total_steps`` env steps or none is left."""
    for hook in hooks:
        hook.on_start(st)
    while st.members and st.steps < st.s.total_steps:
        for hook in hooks:
            hook.before_iteration(st)
        if not st.members:  # every member pruned at its evaluation
            break
        st.out = st.runner.iterate()
        for hook in hooks:
            hook.after_iteration(st)
            if not st.members:  # every member went non-finite: nothing left to log or save
                break
    for hook in hooks:
        hook.on_end(st)
