"""The hooks of a training run (:mod:`lwh.train.loop`): evaluation, metrics, heartbeat,
checkpoints, progress, the removal of members that went non-finite, and the end of a run."""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from lwh.checkpoint import CHECKPOINT_NAME
from lwh.engine.memory import peak_bytes
from lwh.evaluation import eval_metrics, evaluate_run_policies
from lwh.tracking.runlog import about
from lwh.train.jobs import Member
from lwh.train.loop import Hook, LoopState, check_hook_order
from lwh.train.member_checkpoint import MemberCheckpoint, write_member_checkpoint
from lwh.train.pbt import Exploit
from lwh.train.tracked import heartbeat

log = logging.getLogger(__name__)

#: What an env or task adds to a finished run from its final evaluation (the UAV simulator's
#: trajectories and plots): ``writer(member, stats)``.
ArtifactWriter = Callable[[Member, Any], None]


class Evaluate(Hook):
    """Every ``eval.every`` env steps (from step 0), before the iteration: each member's
    learned policy on the fixed evaluation tasks (``eval/*`` metrics)."""

    writes = {"before_iteration": frozenset({"evaluated", "evaluated_at", "last_eval"})}

    def before_iteration(self, st: LoopState) -> None:
        st.evaluated = None
        if st.steps < st.due["eval"]:
            return
        t0, at = time.perf_counter(), st.steps  # the policy's step, taken first
        stats = evaluate_run_policies([st.runner.eval_policy(k) for k in range(len(st.members))], st.s)
        seconds = (time.perf_counter() - t0) / len(st.members)
        rates, st.evaluated, st.evaluated_at = [], [], at
        for m, episodes in zip(st.members, stats, strict=True):
            metrics = eval_metrics(episodes)
            m.best_success = max(m.best_success, metrics["eval/success_rate"])
            metrics["eval/best_success_rate"] = m.best_success
            m.eval_seconds += seconds
            m.tracker.log_metrics(metrics, at)
            st.evaluated.append(metrics)
            rates.append(metrics["eval/success_rate"])
        st.last_eval = "eval success " + " ".join(f"{r:.2f}" for r in rates)
        st.due["eval"] += st.s.eval_every


class DropFailed(Hook):
    """A member whose update went non-finite ends FAILED and leaves the population; the
    others go on exactly as before."""

    writes = {"after_iteration": frozenset({"members", "out", "evaluated"})}
    needs = {"after_iteration": frozenset({"out"})}

    def after_iteration(self, st: LoopState) -> None:
        bad = [k for k, x in enumerate(st.out) if not all(math.isfinite(v) for v in x.values())]
        if not bad:
            return
        for k in bad:
            m = st.members[k]
            shown = ", ".join(f"{key}={v}" for key, v in st.out[k].items())
            m.status = "FAILED"
            m.error = FloatingPointError(
                f"{m.name} ({m.run_dir}): non-finite loss at step {st.steps} ({shown})"
            )
            log.error("%s; it ends FAILED, the others go on", m.error, extra=about(m.run_dir))
        remove_members(st, bad)


def remove_members(st: LoopState, ks: list[int]) -> None:
    """Members ``ks`` leave the population (their status set by the caller); the others go
    on exactly as before."""
    if len(ks) == len(st.members):
        st.members = []
        return
    st.runner.remove(ks)
    if st.out:
        st.out = [x for k, x in enumerate(st.out) if k not in ks]
    if st.evaluated is not None:  # what the hooks after this one read of this evaluation
        st.evaluated = [x for k, x in enumerate(st.evaluated) if k not in ks]
    st.members = [m for k, m in enumerate(st.members) if k not in ks]
    st.progress.runs = len(st.members)


def last_heartbeat(m: Member, st: LoopState) -> None:
    """A member's heartbeat as it leaves the loop: its step and its rate since it started."""
    wall = time.perf_counter() - st.t_start
    heartbeat(m, st.steps, (st.steps - m.start_steps) / max(wall, 1e-9), force=True)


class Prune(Hook):
    """After each evaluation, the members that are trials of a study with a pruner report
    it to their trials (``lwh.tune.prune``); a member its pruner stops ends KILLED, with the
    tag ``lwh.pruned`` saying when and on what, and leaves the population; the others go on
    exactly as before."""

    writes = {"before_iteration": frozenset({"members", "out", "evaluated"})}
    needs = {"before_iteration": frozenset({"evaluated", "evaluated_at"})}

    def __init__(self) -> None:
        self.reporters: dict[int, Any] = {}  # by id(member)

    def on_start(self, st: LoopState) -> None:
        if not any(m.s.sweep_pruner for m in st.members):
            return
        from lwh.tune.prune import reporter_for

        for m in st.members:
            reporter = reporter_for(m.s)
            if reporter is not None:
                self.reporters[id(m)] = reporter

    def before_iteration(self, st: LoopState) -> None:
        if not self.reporters or st.evaluated is None:
            return
        from lwh.tracking.tags import PRUNED_TAG
        from lwh.tune.prune import Pruned

        pruned = []
        for k, (m, metrics) in enumerate(zip(st.members, st.evaluated, strict=True)):
            reporter = self.reporters.get(id(m))
            why = reporter.report(metrics, st.evaluated_at) if reporter is not None else None
            if why is None:
                continue
            m.status, m.error = "KILLED", Pruned(f"{m.name}: trial {reporter.number} {why}")
            log.info("%s", m.error, extra=about(m.run_dir))
            try:
                m.tracker.set_tags({PRUNED_TAG: why})
            except Exception as err:  # a tracking outage: the sweeper still sees it KILLED
                log.warning("%s: could not tag it pruned (%s)", m.name, err, extra=about(m.run_dir))
            last_heartbeat(m, st)  # the step it stopped at, for experiments status
            pruned.append(k)
        if pruned:
            remove_members(st, pruned)


class LogMetrics(Hook):
    """Every ``train.log_every`` env steps: the mean of each member's update metrics since the
    last log (``loss/*``), the runner's interval metrics (``train/*``) and ``train/fps``."""

    writes = {"after_iteration": frozenset({"logged"})}
    needs = {"after_iteration": frozenset({"out", "members"})}

    def on_start(self, st: LoopState) -> None:
        self.t_window, self.steps_window = time.perf_counter(), st.steps

    def after_iteration(self, st: LoopState) -> None:
        for m, x in zip(st.members, st.out, strict=True):
            m.losses.append(x)
        st.logged = st.steps >= st.due["log"]
        if not st.logged:
            return
        fps = (st.steps - self.steps_window) / max(time.perf_counter() - self.t_window, 1e-9)
        for m, extra in zip(st.members, st.runner.log_metrics(), strict=True):
            keys = sorted({k for x in m.losses for k in x})  # an iteration may report none
            metrics = {k: float(np.mean([x[k] for x in m.losses if k in x])) for k in keys}
            metrics.update(extra)
            metrics["train/fps"] = fps
            m.tracker.log_metrics(metrics, st.steps)
            m.losses = []
        self.t_window, self.steps_window = time.perf_counter(), st.steps
        st.due["log"] += st.s.log_every


class Heartbeat(Hook):
    """With each log: every member's ``lwh.progress`` tag (at most every minute), whose rate is
    the one since this process took the run on, evaluations included (what an ETA needs; a
    window's rate swings with evaluations and start-up)."""

    needs = {"after_iteration": frozenset({"logged", "members"})}

    def after_iteration(self, st: LoopState) -> None:
        if st.logged:
            since_start = (st.steps - st.steps_start) / max(time.perf_counter() - st.t_start, 1e-9)
            for m in st.members:
                heartbeat(m, st.steps, since_start)


def save_member(m: Member, st: LoopState, k: int, due: tuple, finished: bool = False) -> None:
    """Member k's checkpoint, in its own run directory, as a run alone writes it."""
    ckpt = MemberCheckpoint(
        runner=st.runner.state_dict(k),
        next=due,
        config=m.flat,
        run_id=m.tracker.run_id,
        pending_losses=[] if finished else m.losses,
        best_success=m.best_success,
        resumed_on=m.resumed_on,
        pbt_lineage=m.lineage,
        finished=finished,
    )
    write_member_checkpoint(ckpt, m.run_dir)


class Checkpoint(Hook):
    """Every ``train.checkpoint_every`` env steps: each member's tracker flushed and its
    checkpoint written (with where the schedules resume)."""

    needs = {"after_iteration": frozenset({"members"})}

    def after_iteration(self, st: LoopState) -> None:
        if st.steps < st.due["checkpoint"]:
            return
        log_at, eval_at, ckpt_at = st.next_points
        for k, m in enumerate(st.members):
            m.tracker.flush()
            save_member(m, st, k, (log_at, eval_at, ckpt_at + st.s.checkpoint_every))
        st.due["checkpoint"] += st.s.checkpoint_every


class Progress(Hook):
    """The progress line (steps, rate, ETA, the last evaluation)."""

    def after_iteration(self, st: LoopState) -> None:
        st.progress.update(st.steps, st.last_eval)

    def on_end(self, st: LoopState) -> None:
        st.progress.close()


class Finish(Hook):
    """At the end: the runner stopped (async workers would go on updating the weights, so
    that the final evaluation, the final checkpoint and result.json all see the same policy),
    then each member's final evaluation (trajectories kept), final checkpoint, the env's
    artifacts (``artifacts``), result.json and last heartbeat; the member ends FINISHED."""

    def __init__(self, artifacts: ArtifactWriter | None = None):
        self.artifacts = artifacts

    def on_end(self, st: LoopState) -> None:
        st.runner.close()
        if not st.members:
            return
        t0 = time.perf_counter()
        policies = [st.runner.eval_policy(k) for k in range(len(st.members))]
        stats = evaluate_run_policies(policies, st.s, record=st.s.eval_trajectories)
        seconds = (time.perf_counter() - t0) / len(st.members)
        for k, (m, episodes) in enumerate(zip(st.members, stats, strict=True)):
            try:
                self._finish(m, episodes, st, k, seconds)
            except Exception as err:  # this member's files or tracker: the others still finish
                log.exception(
                    "%s: the final evaluation's files could not be written", m.name, extra=about(m.run_dir)
                )
                m.status, m.error = "FAILED", err

    def _finish(self, m: Member, episodes: Any, st: LoopState, k: int, eval_seconds: float) -> None:
        final = eval_metrics(episodes)
        m.best_success = max(m.best_success, final["eval/success_rate"])
        final["eval/best_success_rate"] = m.best_success
        m.eval_seconds += eval_seconds
        m.tracker.log_metrics(final, st.steps)
        save_member(m, st, k, st.next_points, finished=True)
        m.tracker.log_artifact(m.run_dir / "checkpoints" / CHECKPOINT_NAME, "checkpoints")
        if self.artifacts is not None:
            self.artifacts(m, episodes)
        wall = time.perf_counter() - st.t_start
        timing = {
            "wall_s": round(wall, 2),
            "eval_s": round(m.eval_seconds, 2),
            "tracking_s": round(m.tracker.seconds, 2),
            "steps": st.steps,
        }
        peak = peak_bytes(st.s.engine)
        if peak is not None:  # the whole population's, on its device
            timing["device_peak_mib"] = round(peak / 2**20, 1)
        (m.run_dir / "result.json").write_text(json.dumps({**final, **timing}, indent=2))
        log.info(
            "%s: final %s; wall %.0f s, evaluation %.1f s (%.1f%%), tracking %.1f s (%.1f%%)",
            m.name,
            json.dumps(final),
            wall,
            m.eval_seconds,
            100 * m.eval_seconds / wall,
            m.tracker.seconds,
            100 * m.tracker.seconds / wall,
            extra=about(m.run_dir),
        )
        last_heartbeat(m, st)
        m.status, m.result = "FINISHED", final


def standard_hooks(artifacts: ArtifactWriter | None = None) -> list[Hook]:
    """The hooks of every run, in the order they run: evaluation, a study's pruning and PBT's
    exploit step (before an iteration); then non-finite members dropped, metrics, heartbeat,
    checkpoint and progress (after it); at the end the progress line closed and the run
    finished. The order is checked against their data flow (:func:`check_hook_order`)."""
    hooks = [
        Evaluate(),
        Prune(),
        Exploit(),
        DropFailed(),
        LogMetrics(),
        Heartbeat(),
        Checkpoint(),
        Progress(),
        Finish(artifacts),
    ]
    check_hook_order(hooks)
    return hooks
