"""The training loop's hooks declare what they read and write; an order that breaks a data
dependency is refused before anything trains."""

from __future__ import annotations

import functools

import pytest
from train_helpers import TINY, make_cfg

from lwh.train import Job, hooks, population, train_population
from lwh.train.loop import PHASES, Hook, HookOrderError, LoopState, check_hook_order, train_loop
from lwh.train.pbt import Exploit


def test_the_standard_order_holds_and_names_every_hook():
    names = [type(h).__name__ for h in hooks.standard_hooks()]
    assert names == [
        "Evaluate", "Prune", "Exploit", "DropFailed", "LogMetrics", "Heartbeat", "Checkpoint", "Progress",
        "Finish",
    ]  # fmt: skip


def test_pbt_before_the_pruner_is_refused():
    # Exploit would rank the scores of members the pruner removes in the same phase.
    order = [hooks.Evaluate(), Exploit(), hooks.Prune(), hooks.LogMetrics()]
    with pytest.raises(HookOrderError) as err:
        check_hook_order(order)
    assert str(err.value) == (
        "Exploit needs LoopState.evaluated in before_iteration as Prune leaves it, but comes before "
        "it: put Exploit after Prune (order: Evaluate, Exploit, Prune, LogMetrics)"
    )


def test_metrics_logged_before_failed_members_are_dropped_is_refused():
    order = [hooks.LogMetrics(), hooks.DropFailed(), hooks.Heartbeat()]
    with pytest.raises(
        HookOrderError, match=r"^LogMetrics needs LoopState.members in after_iteration as DropFailed"
    ):
        check_hook_order(order)


def test_a_hook_whose_input_nobody_writes_is_refused():
    with pytest.raises(HookOrderError) as err:
        check_hook_order([hooks.Prune(), Exploit()])
    assert str(err.value) == (
        "Prune needs LoopState.evaluated in before_iteration, which no hook of [Prune, Exploit] writes there"
    )
    # What the loop writes itself (each iteration's metrics) needs no hook.
    check_hook_order([hooks.DropFailed()])


def test_train_loop_refuses_a_bad_order_before_any_hook_runs():
    called = []

    class Spy(Hook):
        def on_start(self, st: LoopState) -> None:
            called.append("on_start")

    with pytest.raises(HookOrderError):
        train_loop(None, [Spy(), hooks.Heartbeat(), hooks.LogMetrics()])  # type: ignore[arg-type]
    assert called == []


def test_removing_members_keeps_this_evaluation_aligned_with_them():
    # The pruner removes members before PBT ranks this evaluation: their scores go with them.
    class Runner:
        def remove(self, ks):
            self.removed = ks

    class Line:
        runs = 3

    st = LoopState.__new__(LoopState)
    st.members, st.runner, st.progress = ["a", "b", "c"], Runner(), Line()
    st.out = [{"x": 0.0}, {"x": 1.0}, {"x": 2.0}]
    st.evaluated = [{"eval/success_rate": v} for v in (0.1, 0.2, 0.3)]
    hooks.remove_members(st, [1])
    assert st.members == ["a", "c"] and st.runner.removed == [1] and st.progress.runs == 2
    assert st.out == [{"x": 0.0}, {"x": 2.0}]
    assert st.evaluated == [{"eval/success_rate": 0.1}, {"eval/success_rate": 0.3}]


def test_every_hook_writes_only_what_it_declares(tmp_path, monkeypatch):
    # A real population (PBT on, so its exploit step acts) with every write to the loop's
    # state recorded against the hook and phase that made it.
    current: list[tuple[str, str]] = []
    written: set[tuple[str, str, str]] = set()

    class Recording(LoopState):
        def __setattr__(self, name, value):
            if current:
                written.add((*current[-1], name))
            super().__setattr__(name, value)

    def recorded(method, hook_name, phase):
        @functools.wraps(method)
        def call(st):
            current.append((hook_name, phase))
            try:
                method(st)
            finally:
                current.pop()

        return call

    def loop(st, hook_list):
        st.__class__ = Recording
        for h in hook_list:
            for phase in PHASES:
                setattr(h, phase, recorded(getattr(h, phase), type(h).__name__, phase))
        train_loop(st, hook_list)

    monkeypatch.setattr(population, "train_loop", loop)
    pbt = ["pbt=truncation", "pbt.interval=1600", "tracking=none"]
    jobs = [Job(make_cfg(*TINY, f"seed={s}", *pbt), tmp_path / f"m{s}", [f"seed={s}"]) for s in range(2)]
    assert [o.status for o in train_population(jobs, tmp_path)] == ["FINISHED", "FINISHED"]
    by_name = {type(h).__name__: type(h) for h in hooks.standard_hooks()}
    assert {(n, p) for n, p, _ in written} >= {
        ("Evaluate", "before_iteration"),
        ("LogMetrics", "after_iteration"),
    }
    for name, phase, field in sorted(written):
        assert field in by_name[name].writes.get(phase, ()), f"{name}.{phase} writes {field} undeclared"
