"""The training loop: iterate the runner until the budget is spent, calling hooks.

Everything done on a schedule (evaluate, log, heartbeat, checkpoint, progress), the removal of
members that went non-finite and the end of the run (final evaluation, artifacts, result
files) is a :class:`Hook`; the loop knows only the :class:`~lwh.algos.Runner` protocol and
the hooks, in the manner of SB3's callbacks. The hooks of a run are made by
:func:`lwh.train.hooks.standard_hooks`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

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


#: The phases a hook is called in, in the order the loop calls them.
PHASES = ("on_start", "before_iteration", "after_iteration", "on_end")
#: What the loop itself writes before a phase's hooks run: each iteration's metrics.
LOOP_WRITES: Mapping[str, frozenset[str]] = {"after_iteration": frozenset({"out"})}


class HookOrderError(ValueError):
    """A hook comes before one that writes what it needs (:func:`check_hook_order`)."""


class Hook:
    """Called by :func:`train_loop`; every method is optional.

    A hook declares its data flow through :class:`LoopState`, by phase (a key of
    :data:`PHASES`): ``writes``, the fields it changes there, and ``needs``, the fields whose
    value in that phase, as every hook that writes them leaves it, it reads. The order of a
    run's hooks is checked against these before training (:func:`check_hook_order`).
    """

    writes: ClassVar[Mapping[str, frozenset[str]]] = {}
    needs: ClassVar[Mapping[str, frozenset[str]]] = {}

    def on_start(self, st: LoopState) -> None:
        """Before the first iteration."""

    def before_iteration(self, st: LoopState) -> None:
        """Before each collect-and-update."""

    def after_iteration(self, st: LoopState) -> None:
        """After each collect-and-update (``st.out`` holds its metrics)."""

    def on_end(self, st: LoopState) -> None:
        """After the last iteration, when the budget is spent or no member is left."""


def check_hook_order(hooks: Sequence[Hook]) -> None:
    """Refuse an order that breaks a data dependency: for every field a hook needs in a
    phase, some other hook (or the loop, :data:`LOOP_WRITES`) writes it in that phase, and
    every other hook that does comes before it.

    Raises:
        HookOrderError: naming the hook, the field and the phase, and the hook to move.
    """
    names = [type(h).__name__ for h in hooks]
    for phase in PHASES:
        for i, hook in enumerate(hooks):
            for name in sorted(hook.needs.get(phase, ())):
                writers = [j for j, h in enumerate(hooks) if j != i and name in h.writes.get(phase, ())]
                if not writers and name not in LOOP_WRITES.get(phase, ()):
                    raise HookOrderError(
                        f"{names[i]} needs LoopState.{name} in {phase}, which no hook of "
                        f"[{', '.join(names)}] writes there"
                    )
                late = [names[j] for j in writers if j > i]
                if late:
                    raise HookOrderError(
                        f"{names[i]} needs LoopState.{name} in {phase} as {', '.join(late)} "
                        f"leave{'s' if len(late) == 1 else ''} it, but comes before "
                        f"{'it' if len(late) == 1 else 'them'}: put {names[i]} after "
                        f"{late[-1]} (order: {', '.join(names)})"
                    )


def train_loop(st: LoopState, hooks: list[Hook]) -> None:
    """Train until every member has ``st.s.total_steps`` env steps or none is left (the
    hooks' order checked first: :func:`check_hook_order`)."""
    check_hook_order(hooks)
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
