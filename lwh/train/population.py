"""One population's life: its runs' locks and tracked runs, its runner, the loop, and
whatever way it ends (finished, a member non-finite, an error, Ctrl-C or SIGTERM)."""

from __future__ import annotations

import logging
import signal
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from threadpoolctl import threadpool_limits

from lwh.algos import ALGOS, Runner
from lwh.engine.memory import check_fits
from lwh.errors import ConfigError
from lwh.machine import MACHINE_TAG, RESUMED_ON_TAG, machine_tags, resumed_on, resumed_on_tag
from lwh.progress import ProgressLine
from lwh.runlock import RunLock
from lwh.tracking.runlog import about
from lwh.tracking.tags import FAILURE_TAG, LWH_TAG_PREFIX, OVERRIDES_TAG, POPULATION_TAG, RUN_DIR_TAG
from lwh.train.hooks import standard_hooks
from lwh.train.jobs import Member, Outcome
from lwh.train.loop import LoopState, train_loop
from lwh.train.tracked import TimedTracker, git_tags, make_tracker, resumed_before, sweep_tags
from lwh.train.uav_artifacts import final_artifacts

log = logging.getLogger(__name__)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's pre-emption) is handled like Ctrl-C: the run ends KILLED."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def run_population(members: list[Member], launch_dir: Path, label: str | None = None) -> None:
    """Train one population to its end; each member's status, result and error are set.
    KeyboardInterrupt (Ctrl-C, SIGTERM) ends the members KILLED and is raised again."""
    s = members[0].s
    try:
        _check_device_memory(members)
    except ConfigError as err:  # refused before anything was written
        for m in members:
            m.status, m.error = "FAILED", err
        return
    torch.set_num_threads(s.torch_threads)
    # numpy's BLAS (acting, evaluation) on tiny matrices: threads only contend.
    threadpool_limits(1, user_api="blas")
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (some launchers): leave signals alone
        previous = None
    runner: Runner | None = None
    try:
        members = _lock(members)
        if not members:
            return
        _track(members, launch_dir)
        runner = ALGOS[s.algo_name].make(s.algo, [m.s.context for m in members])
        if not isinstance(runner, Runner):
            raise TypeError(f"algo={s.algo_name}: its factory returned {type(runner).__name__}, not a Runner")
        st = _begin(members, runner, label)
        train_loop(st, standard_hooks(final_artifacts(s)))
    except (KeyboardInterrupt, SystemExit) as err:  # Ctrl-C, SIGTERM, a scheduler's exit
        for m in members:
            if m.status != "FINISHED" and m.error is None:
                m.status, m.error = "KILLED", err
        raise
    except Exception as err:
        log.exception(
            "population %s failed",
            ", ".join(m.name for m in members),
            extra=about(*(m.run_dir for m in members)),
        )
        for m in members:
            if m.status != "FINISHED" and m.error is None:
                m.status, m.error = "FAILED", err
    finally:
        if runner is not None:
            runner.close()
        _close(members)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _check_device_memory(members: list[Member]) -> None:
    """Refuse (ConfigError, nothing written) a population too large for its device's memory."""
    s = members[0].s
    spec = ALGOS[s.algo_name]
    engine = s.engine
    if engine.is_numpy or spec.member_bytes is None:
        return
    try:
        check_fits(engine, len(members), spec.member_bytes(s.algo, s.context))
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _lock(members: list[Member]) -> list[Member]:
    """Take each run's lock; a run locked since it was planned (a sweep run twice at once) is
    left to the process that holds it (RUNNING, "running elsewhere")."""
    free = []
    for m in members:
        m.lock = RunLock(m.run_dir)
        if m.lock.acquire():
            free.append(m)
        else:
            m.lock, m.status, m.skipped = None, "RUNNING", "running elsewhere"
            log.warning(
                "%s: another process trains the run in %s now; left to it",
                m.name,
                m.run_dir,
                extra=about(m.run_dir),
            )
    return free


def _track(members: list[Member], launch_dir: Path) -> None:
    """Start (or resume) each member's tracked run with its tags."""
    tags = {**git_tags(Path(__file__).resolve().parent), **machine_tags()}
    for k, m in enumerate(members):
        member_tags = {
            **tags,
            **sweep_tags(m),
            OVERRIDES_TAG: " ".join(m.job.overrides),
            RUN_DIR_TAG: str(m.run_dir.resolve()),
            POPULATION_TAG: f"{k + 1}/{len(members)}",
        }
        resume_id = m.ckpt.run_id if m.ckpt is not None else None
        m.tracker = TimedTracker(make_tracker(m.s, launch_dir, m.name, member_tags, resume_id))
        if resume_id is not None:  # its first machine stays in host.machine
            resumed = {key: v for key, v in member_tags.items() if key.startswith(LWH_TAG_PREFIX)}
            m.resumed_on = resumed_on(resumed_before(m), member_tags[MACHINE_TAG])
            m.tracker.set_tags({**resumed, RESUMED_ON_TAG: resumed_on_tag(m.resumed_on)})


def _begin(members: list[Member], runner: Runner, label: str | None) -> LoopState:
    """Resume the members from their checkpoints, or record a new run's params, config and
    datasets; the loop's state."""
    s = members[0].s
    due = {"log": 0, "eval": 0, "checkpoint": s.checkpoint_every}
    if members[0].ckpt is not None:
        ckpts = [m.ckpt for m in members]
        assert all(c is not None for c in ckpts), "a population resumes together"
        runner.load_state_dict([c.runner for c in ckpts])  # type: ignore[union-attr]
        due["log"], due["eval"], due["checkpoint"] = members[0].ckpt.next
        for m, c in zip(members, ckpts, strict=True):
            assert c is not None
            m.losses = list(c.pending_losses)
            m.best_success = c.best_success
            m.lineage = list(c.pbt_lineage)
            m.start_steps = runner.global_steps
        log.info(
            "resumed %d run(s) from step %d",
            len(members),
            runner.global_steps,
            extra=about(*(m.run_dir for m in members)),
        )
    else:
        for m in members:
            m.tracker.log_params({k: v for k, v in m.flat.items() if not k.startswith("sweep.")})
            m.run_dir.mkdir(parents=True, exist_ok=True)
            (m.run_dir / "config.yaml").write_text(OmegaConf.to_yaml(m.job.cfg, resolve=True))
            m.tracker.log_artifact(m.run_dir / "config.yaml")
        for k, m in enumerate(members):
            for ds in runner.datasets(k):
                m.tracker.log_dataset(**ds)
    progress = ProgressLine(
        _label(members, label), total=s.total_steps, start=runner.global_steps, runs=len(members)
    )
    return LoopState(
        list(members), runner, s, due, progress, t_start=time.perf_counter(), steps_start=runner.global_steps
    )


def _label(members: list[Member], label: str | None) -> str:
    """The progress line's name: the run, or the population and what its members vary."""
    if label is not None:
        return label
    s = members[0].s
    if len(members) == 1:
        return f"{s.algo_name}/{s.prior} seed {s.seed}"
    varied = [k for k in ("seed", "sigma_h", "beta") if len({getattr(m.s, k) for m in members}) > 1]
    shown = "; ".join(f"{k} " + ",".join(f"{getattr(m.s, k):g}" for m in members) for k in varied)
    return f"{s.algo_name}/{s.prior} x{len(members)} ({shown or 'identical'})"


def _close(members: list[Member]) -> None:
    """Close every tracked run with its status (a failure's message as a tag) and release
    every lock, whatever fails on the way."""
    for m in members:
        if m.tracker is not None:
            if m.status == "FAILED" and m.error is not None:
                try:
                    m.tracker.set_tags({FAILURE_TAG: str(m.error)[:5000]})
                except Exception:  # the tracker is what failed: still try to close it
                    log.exception("could not tag %s", m.name, extra=about(m.run_dir))
            try:
                m.tracker.close(m.status)
            except Exception:  # the others still close, and every lock is released
                log.exception("could not close %s's tracked run", m.name, extra=about(m.run_dir))
        if m.lock is not None:
            m.lock.release()


def train_planned(members: list[Member], launch_dir: Path, label: str | None = None) -> list[Outcome]:
    """Train one planned population (:func:`lwh.train.plan`); each member's outcome, in order."""
    run_population(members, launch_dir, label)
    return [m.outcome() for m in members]
