"""``train(cfg)``: one run from a composed config to a tracked, checkpointed result;
``train_population(jobs)``: several runs, trained in populations (one code path: a single
run is a population of one)."""

from __future__ import annotations

import json
import logging
import math
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from threadpoolctl import threadpool_limits

from lwh.algos import ALGOS, Runner
from lwh.checkpoint import (
    CHECKPOINT_NAME,
    PREVIOUS_NAME,
    CheckpointError,
    find_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from lwh.config import ConfigError, Settings, flatten, validate
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.evaluation import eval_metrics, evaluate_run_policies
from lwh.machine import MACHINE_TAG, RESUMED_ON_TAG, machine_tags, machines_in, resumed_on, resumed_on_tag
from lwh.progress import ProgressLine
from lwh.runlock import LOCK_NAME, STALE_S, RunLock, is_locked
from lwh.runs.rollout import EpisodeStats
from lwh.sweep import KEY_EXCLUDED, KEY_EXCLUDED_PREFIXES, KEY_NEUTRAL, run_key
from lwh.tracking import NullTracker, Tracker
from lwh.viz import plot_trajectory

log = logging.getLogger(__name__)

#: Keys that may differ between a run and its resumption (and any ``sweep.*``: which sweep
#: launched it).
RESUMABLE_KEYS = ("train.resume_from", "train.total_steps", "tracking.flush_every_s")
#: Seconds between a run's ``lwh.progress`` tags (its heartbeat for ``experiments status``).
HEARTBEAT_S = 60.0


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's pre-emption) is handled like Ctrl-C: the run ends KILLED."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def git_tags(directory: Path) -> dict[str, str]:
    """``git.commit`` and ``git.dirty`` of the repository at ``directory`` (if any)."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=directory,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"git.commit": "unknown", "git.dirty": "unknown"}
    return {"git.commit": commit, "git.dirty": str(bool(status.strip())).lower()}


def make_tracker(
    s: Settings, launch_dir: Path, run_name: str, tags: dict[str, str], resume_run_id: str | None
) -> Tracker:
    """MLflow (default) or nothing."""
    if s.tracking_backend == "none":
        return NullTracker()
    from lwh.tracking.mlflow_tracker import MlflowTracker, default_tracking_uri

    uri = s.tracking_uri or default_tracking_uri(launch_dir)
    return MlflowTracker(
        uri, s.experiment, launch_dir / "mlruns", run_name, tags, resume_run_id, s.flush_every_s
    )


def _check_resumable(saved: dict[str, Any], now: dict[str, Any], sweep: bool = False) -> None:
    """Raise ConfigError if the run cannot continue with config ``now``; a sweep's resume
    (``sweep``) also ignores what the run key ignores (tracking, resume fields). A setting
    added since the checkpoint was written counts as its neutral value there
    (``lwh.sweep.KEY_NEUTRAL``)."""
    saved = {**{k: v for k, v in KEY_NEUTRAL.items() if k in now}, **saved}
    diff = sorted(
        k
        for k in set(saved) | set(now)
        if k not in RESUMABLE_KEYS
        and not k.startswith("sweep.")
        and not (sweep and (k.startswith(KEY_EXCLUDED_PREFIXES) or k in KEY_EXCLUDED))
        and saved.get(k) != now.get(k)
    )
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff[:5])
        raise ConfigError(f"cannot resume: the config differs from the checkpoint's ({shown})")


#: Config keys in which the members of one population may differ (besides where they resume).
MEMBER_KEYS = ("seed", "sigma_h", "beta", "train.resume_from")


def population_key(flat: dict[str, Any]) -> str:
    """What runs must share to train as one population: their flattened config without
    :data:`MEMBER_KEYS` (a stable string)."""
    kept = {k: v for k, v in flat.items() if k not in MEMBER_KEYS and not k.startswith("sweep.")}
    return json.dumps(kept, sort_keys=True, default=str)


@dataclass
class Job:
    """One run to train: its composed config, its directory and its command-line overrides."""

    cfg: DictConfig
    run_dir: Path | None = None
    overrides: list[str] = field(default_factory=list)
    #: A sweep's job: skip the run if it finished before (same key and experiment), resume
    #: it if it was interrupted (``sweep.reuse=false`` turns this off).
    reuse: bool = False


@dataclass
class Outcome:
    """How a run ended: ``FINISHED`` (with its final evaluation), ``FAILED`` or ``KILLED``."""

    status: str
    run_dir: Path | None
    result: dict[str, float] | None = None
    error: BaseException | None = None
    #: Why it did not train now: "finished before" (status FINISHED) or "running elsewhere"
    #: (status RUNNING); "" when it trained.
    skipped: str = ""


@dataclass
class _Member:
    """A run of a population as the loop drives it."""

    job: Job
    s: Settings
    flat: dict[str, Any]
    run_dir: Path
    ckpt: dict[str, Any] | None
    name: str = ""
    key: str = ""  # the run key (lwh.sweep.run_key)
    skipped: str = ""  # see Outcome.skipped
    lock: RunLock | None = None
    last_beat: float = -math.inf
    start_steps: int = 0  # env steps done before this process (a resumed run)
    tracker: Any = None
    losses: list[dict[str, float]] = field(default_factory=list)
    eval_seconds: float = 0.0
    best_success: float = -math.inf  # the best evaluation so far (POfD's Table I entry)
    resumed_on: list[str] = field(default_factory=list)  # the machines it was resumed on, in order
    status: str = "FAILED"
    error: BaseException | None = None
    result: dict[str, float] | None = None

    @property
    def resume_point(self) -> tuple:
        """Where it resumes (members of a population resume together)."""
        if self.ckpt is None:
            return ()
        return (int(self.ckpt["runner"]["global_steps"]), tuple(self.ckpt["next"]))


def _tracking_uri(s: Settings, launch_dir: Path) -> str:
    from lwh.tracking.mlflow_tracker import default_tracking_uri

    return s.tracking_uri or default_tracking_uri(launch_dir)


@dataclass(frozen=True)
class _Earlier:
    """What a sweep's job does with the earlier runs of its key: ``train``, ``skip`` (``why``:
    "finished before", with its ``result``, or "running elsewhere") or ``resume`` (in
    ``run_dir``)."""

    action: str
    run_dir: Path | None = None
    why: str = ""
    result: dict[str, float] | None = None


def _reuse(s: Settings, key: str, launch_dir: Path, retire: bool = True) -> _Earlier:
    """Look up the earlier runs of ``key`` (newest first) and decide (see docs/sweeps.md)."""
    from lwh.tracking.previous import previous_runs, retire_run

    uri = _tracking_uri(s, launch_dir)
    earlier = previous_runs(uri, s.experiment, key)
    # A finished run of the key settles it, whatever came after it (a run restored from an
    # export keeps its old start time; a later attempt may have been cut short).
    finished = [prev for prev in earlier if prev.status == "FINISHED"]
    if finished:
        prev = finished[0]
        result = _earlier_result_in(prev.run_dir) if prev.run_dir is not None else None
        if result is None and prev.success_rate is not None:  # its directory is elsewhere
            result = {"eval/success_rate": prev.success_rate}
        return _Earlier("skip", prev.run_dir, "finished before", result)
    for prev in earlier:
        if prev.status == "FAILED":
            log.info("run %s (key %s) failed before: training it anew", prev.run_id, key)
            return _Earlier("train")  # the failed run stays, for its record
        # RUNNING or KILLED: alive elsewhere, or interrupted (kill -9 leaves RUNNING). The
        # run directory's lock tells; where there is none to see, a recent heartbeat.
        lock_seen = prev.run_dir is not None and (prev.run_dir / LOCK_NAME).is_file()
        if lock_seen and is_locked(prev.run_dir):
            return _Earlier("skip", prev.run_dir, "running elsewhere")
        if not lock_seen and prev.status == "RUNNING" and time.time() - prev.last_seen_s < STALE_S:
            return _Earlier("skip", prev.run_dir, "running elsewhere")
        if prev.run_dir is None or not prev.run_dir.is_dir():
            # Its directory (and any checkpoint) is not on this machine: train anew, and leave
            # the earlier run alone (it may live on elsewhere).
            log.info(
                "run %s (key %s): its directory %s is not here; training it anew",
                prev.run_id,
                key,
                prev.run_dir,
            )
            return _Earlier("train")
        try:
            state, _ = load_checkpoint(find_checkpoint(prev.run_dir))
        except (FileNotFoundError, CheckpointError) as err:
            log.info("run %s (key %s) has no usable checkpoint (%s)", prev.run_id, key, err)
        else:
            if state.get("run_id") == prev.run_id:
                return _Earlier("resume", prev.run_dir)
        if retire:
            log.info("run %s (key %s) stopped before a checkpoint: training it anew", prev.run_id, key)
            retire_run(uri, prev.run_id, "interrupted before its first checkpoint; trained anew")
        return _Earlier("train")
    return _Earlier("train")


def _prepare(job: Job, launch_dir: Path) -> _Member:
    """Validate a job and find its checkpoint (ConfigError if it cannot run)."""
    cfg = job.cfg
    s = validate(cfg)
    run_dir = Path(job.run_dir or Path.cwd())
    flat = flatten(cfg)
    key = run_key(flat)
    name = f"{s.algo_name}-{s.prior}-s{s.seed}"
    ckpt_state: dict[str, Any] | None = None
    resuming = False  # a sweep's job resuming its interrupted run
    if job.reuse and s.sweep_reuse and s.tracking_backend == "mlflow" and s.resume_from is None:
        earlier = _reuse(s, key, launch_dir)
        if earlier.action == "skip":
            log.info("%s: %s (%s), skipped", name, earlier.why, earlier.run_dir)
            member = _Member(job, s, flat, earlier.run_dir or run_dir, None, name=name, key=key)
            member.skipped, member.result = earlier.why, earlier.result
            return member
        if earlier.action == "resume":
            assert earlier.run_dir is not None
            log.info("%s: resuming the interrupted run in %s", name, earlier.run_dir)
            run_dir = earlier.run_dir
            resuming = True
    if s.resume_from is not None:
        try:
            ckpt_path = find_checkpoint(s.resume_from)
        except FileNotFoundError as err:
            raise ConfigError(f"train.resume_from: {err}") from None
        run_dir = ckpt_path.parent.parent  # keep writing into the original run's directory
    else:
        # A re-queued job restarts in place.
        ckpt_path = run_dir / "checkpoints" / CHECKPOINT_NAME
        if not ckpt_path.is_file() and (run_dir / "checkpoints" / PREVIOUS_NAME).is_file():
            ckpt_path = run_dir / "checkpoints" / PREVIOUS_NAME
    if ckpt_path.is_file():
        try:
            ckpt_state, _ = load_checkpoint(ckpt_path)
        except CheckpointError as err:
            raise ConfigError(str(err)) from None
        _check_resumable(ckpt_state["config"], flat, sweep=resuming)
    if ckpt_state is not None and ckpt_state.get("finished") and not resuming:
        # (A sweep resuming a run that was killed after its final checkpoint but before its
        # MLflow run was closed repeats the final evaluation and closes it.)
        done = ckpt_state["runner"]["global_steps"]
        if done >= s.total_steps:
            raise ConfigError(
                f"the run in {run_dir} already finished at {done} steps; "
                "raise train.total_steps to continue it"
            )
    return _Member(job, s, flat, run_dir, ckpt_state, name=name, key=key)


def earlier_outcome(job: Job, launch_dir: Path) -> Outcome | None:
    """A sweep's job that need not train now: its run finished before (status FINISHED,
    ``skipped="finished before"``) or is being trained elsewhere (RUNNING); None otherwise
    (including a config that does not validate: training it reports the error). Launchers
    ask this before they plan populations, so that a re-run re-forms them from the
    unfinished runs."""
    if not job.reuse:
        return None
    try:
        s = validate(job.cfg)
    except ConfigError:
        return None
    if not s.sweep_reuse or s.tracking_backend != "mlflow" or s.resume_from is not None:
        return None
    earlier = _reuse(s, run_key(flatten(job.cfg)), launch_dir, retire=False)
    if earlier.action != "skip":
        return None
    if earlier.why == "finished before":
        return Outcome("FINISHED", earlier.run_dir, earlier.result, skipped=earlier.why)
    return Outcome("RUNNING", earlier.run_dir, skipped=earlier.why)


def train(
    cfg: DictConfig,
    run_dir: Path | None = None,
    launch_dir: Path | None = None,
    overrides: list[str] | None = None,
    reuse: bool = False,
) -> dict[str, float]:
    """Train one run (a population of one): validate, (resume,) collect and update,
    evaluate, track, checkpoint.

    Args:
        cfg: the composed config (conf/config.yaml).
        run_dir: where checkpoints and files go (Hydra's output dir).
        launch_dir: where the command was started (the default MLflow store lives there).
        overrides: the command-line overrides, recorded as a tag.
        reuse: a sweep's job (see :attr:`Job.reuse`).

    Returns:
        The final evaluation's metrics (of the earlier run, if it was skipped as finished).

    Raises:
        ConfigError: a bad setting (nothing was written); the run's error if it failed;
        KeyboardInterrupt if it was interrupted.
    """
    (outcome,) = train_population([Job(cfg, run_dir, list(overrides or []), reuse)], launch_dir)
    if outcome.error is not None:
        raise outcome.error
    if outcome.skipped == "running elsewhere":
        raise ConfigError(f"the run in {outcome.run_dir} is being trained by another process now")
    return outcome.result or {}  # a run skipped as finished whose result is not readable here


def train_population(
    jobs: list[Job], launch_dir: Path | None = None, label: str | None = None
) -> list[Outcome]:
    """Train several runs together, as populations: the runs that differ only in
    ``seed``, ``sigma_h`` and ``beta`` (and resume at the same step) train in one process as
    one population; others form populations of their own, trained one after another.

    Each run is its own tracked run with the params, metrics, artifacts, checkpoint and
    result file it would have alone. A run with a bad config fails alone, before anything
    is written; a member whose update goes non-finite ends FAILED and the others go on.

    Returns:
        One :class:`Outcome` per job, in order. KeyboardInterrupt (Ctrl-C, SIGTERM) ends
        the runs KILLED and is raised again.
    """
    launch_dir = Path(launch_dir or Path.cwd())
    outcomes: list[Outcome | None] = [None] * len(jobs)
    groups: dict[tuple, list[tuple[int, _Member]]] = {}
    for i, job in enumerate(jobs):
        try:
            member = _prepare(job, launch_dir)
        except Exception as err:  # a bad config, an unreadable checkpoint: this job alone fails
            if not isinstance(err, ConfigError):
                log.exception("job %d could not start", i)
            outcomes[i] = Outcome("FAILED", job.run_dir, error=err)
            continue
        if member.skipped:
            status = "FINISHED" if member.skipped == "finished before" else "RUNNING"
            outcomes[i] = Outcome(status, member.run_dir, member.result, skipped=member.skipped)
            continue
        spec = ALGOS[member.s.algo_name]
        key: tuple = (population_key(member.flat), member.resume_point)
        if not spec.can_share(member.s.algo):
            key += (i,)
        groups.setdefault(key, []).append((i, member))
    for group in groups.values():
        members = [m for _, m in group]
        _run_population(members, launch_dir, label)
        for i, m in group:
            outcomes[i] = Outcome(m.status, m.run_dir, m.result, m.error, skipped=m.skipped)
    return [o for o in outcomes if o is not None]


def _earlier_result_in(run_dir: Path) -> dict[str, float] | None:
    """A skipped run's final evaluation, from its result.json (None if it has none here)."""
    try:
        result = json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError):
        return None
    return {k: float(v) for k, v in result.items() if k.startswith("eval/")}


def sweep_tags(m: _Member) -> dict[str, str]:
    """The run's key and its place in a sweep, as MLflow tags."""
    tags = {"lwh.run_key": m.key}
    if m.s.sweep_name:
        tags["lwh.sweep"] = m.s.sweep_name
        tags["lwh.variant"] = m.s.sweep_variant
        tags["lwh.cell"] = m.s.sweep_cell
        tags["lwh.sweep_args"] = m.s.sweep_args
    return tags


def _heartbeat(m: _Member, steps: int, fps: float, force: bool = False) -> None:
    """``lwh.progress``: steps done, the run's rate since this process took it on (start or
    resume, evaluations included), the steps it took it on at and the time (what
    ``experiments status`` reads); at most every HEARTBEAT_S seconds."""
    now = time.time()
    if force or now - m.last_beat >= HEARTBEAT_S:
        progress = {
            "steps": int(steps),
            "total": m.s.total_steps,
            "fps": round(fps, 1),
            "time": int(now),  # whole seconds, never later than the beat
            "start_steps": m.start_steps,  # where this process took it on: fps is since then
        }
        m.last_beat = now
        try:
            m.tracker.set_tags({"lwh.progress": json.dumps(progress)})
        except Exception as err:  # a tracking outage must not stop training
            log.warning("%s: could not write its progress tag (%s)", m.name, err)


def _resumed_before(m: _Member) -> list[str]:
    """The machines a resumed run was resumed on before: its checkpoint's list, else (a
    checkpoint from before the list) its ``host.resumed_on`` tag."""
    assert m.ckpt is not None
    if "resumed_on" in m.ckpt:
        return list(m.ckpt["resumed_on"])
    return machines_in(getattr(m.tracker, "previous_tags", {}).get(RESUMED_ON_TAG, ""))


def _run_population(members: list[_Member], launch_dir: Path, label: str | None) -> None:
    """Train one population to its end; each member's status, result and error are set."""
    s = members[0].s
    torch.set_num_threads(s.torch_threads)
    # numpy's BLAS (acting, evaluation) on tiny matrices: threads only contend.
    threadpool_limits(1, user_api="blas")
    tags = {**git_tags(Path(__file__).resolve().parent), **machine_tags()}
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (some launchers): leave signals alone
        previous = None
    runner: Runner | None = None
    try:
        busy = []
        for m in members:
            m.lock = RunLock(m.run_dir)
            if not m.lock.acquire():  # taken since it was planned (a sweep run twice at once)
                m.lock, m.status, m.skipped = None, "RUNNING", "running elsewhere"
                log.warning("%s: another process trains the run in %s now; left to it", m.name, m.run_dir)
                busy.append(m)
        members = [m for m in members if m not in busy]
        if not members:
            return
        for k, m in enumerate(members):
            member_tags = {
                **tags,
                **sweep_tags(m),
                "hydra.overrides": " ".join(m.job.overrides),
                "run_dir": str(m.run_dir.resolve()),
                "population": f"{k + 1}/{len(members)}",
            }
            resume_id = m.ckpt.get("run_id") if m.ckpt else None
            m.tracker = _TimedTracker(make_tracker(m.s, launch_dir, m.name, member_tags, resume_id))
            if resume_id is not None:  # its first machine stays in host.machine
                assert m.ckpt is not None
                resumed = {k: v for k, v in member_tags.items() if k.startswith("lwh.")}
                m.resumed_on = resumed_on(_resumed_before(m), member_tags[MACHINE_TAG])
                m.tracker.set_tags({**resumed, RESUMED_ON_TAG: resumed_on_tag(m.resumed_on)})
        runner = ALGOS[s.algo_name].make(s.algo, [m.s.context for m in members])
        if not isinstance(runner, Runner):
            raise TypeError(f"algo={s.algo_name}: its factory returned {type(runner).__name__}, not a Runner")
        _train_loop(members, runner, label)
    except (KeyboardInterrupt, SystemExit) as err:  # Ctrl-C, SIGTERM, a scheduler's exit
        for m in members:
            if m.status != "FINISHED" and m.error is None:
                m.status, m.error = "KILLED", err
        raise
    except Exception as err:
        log.exception("population %s failed", ", ".join(m.name for m in members))
        for m in members:
            if m.status != "FINISHED" and m.error is None:
                m.status, m.error = "FAILED", err
    finally:
        if runner is not None:
            runner.close()
        for m in members:
            if m.tracker is not None:
                if m.status == "FAILED" and m.error is not None:
                    try:
                        m.tracker.set_tags({"failure": str(m.error)[:5000]})
                    except Exception:  # the tracker is what failed: still try to close it
                        log.exception("could not tag %s", m.name)
                try:
                    m.tracker.close(m.status)
                except Exception:  # the others still close, and every lock is released
                    log.exception("could not close %s's tracked run", m.name)
            if m.lock is not None:
                m.lock.release()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _save(m: _Member, runner: Runner, k: int, nxt: tuple, finished: bool = False) -> None:
    """Member k's checkpoint, in its own run directory, as a run alone writes it."""
    state = {
        "runner": runner.state_dict(k),
        "next": nxt,
        "pending_losses": [] if finished else m.losses,
        "config": m.flat,
        "run_id": m.tracker.run_id,
        "best_success": m.best_success,
        "resumed_on": m.resumed_on,
    }
    if finished:
        state["finished"] = True
    save_checkpoint(state, m.run_dir / "checkpoints")


def _train_loop(members: list[_Member], runner: Runner, label: str | None) -> None:
    s = members[0].s
    next_log, next_eval, next_ckpt = 0, 0, s.checkpoint_every
    if members[0].ckpt is not None:
        runner.load_state_dict([m.ckpt["runner"] for m in members])
        next_log, next_eval, next_ckpt = members[0].ckpt["next"]
        for m in members:
            m.losses = m.ckpt["pending_losses"]
            m.best_success = float(m.ckpt.get("best_success", -math.inf))
        log.info("resumed %d run(s) from step %d", len(members), runner.global_steps)
        for m in members:
            m.start_steps = runner.global_steps
    else:
        for m in members:
            m.tracker.log_params({k: v for k, v in m.flat.items() if not k.startswith("sweep.")})
            m.run_dir.mkdir(parents=True, exist_ok=True)
            (m.run_dir / "config.yaml").write_text(OmegaConf.to_yaml(m.job.cfg, resolve=True))
            m.tracker.log_artifact(m.run_dir / "config.yaml")
        datasets = getattr(runner, "datasets", None)
        for k, m in enumerate(members):
            for ds in datasets(k) if datasets is not None else []:
                m.tracker.log_dataset(**ds)

    alive = list(members)  # runner member k is alive[k]
    if label is None:
        label = f"{s.algo_name}/{s.prior} seed {s.seed}"
        if len(members) > 1:
            varied = [k for k in ("seed", "sigma_h", "beta") if len({getattr(m.s, k) for m in members}) > 1]
            shown = "; ".join(f"{k} " + ",".join(f"{getattr(m.s, k):g}" for m in members) for k in varied)
            label = f"{s.algo_name}/{s.prior} x{len(members)} ({shown or 'identical'})"
    progress = ProgressLine(label, total=s.total_steps, start=runner.global_steps, runs=len(alive))
    t_start, steps_start = time.perf_counter(), runner.global_steps
    last_eval = ""
    t_window, steps_window = t_start, steps_start
    while alive and runner.global_steps < s.total_steps:
        if runner.global_steps >= next_eval:
            t0, at = time.perf_counter(), runner.global_steps  # the policy's step, taken first
            policies = [runner.eval_policy(k) for k in range(len(alive))]
            stats = evaluate_run_policies(policies, s)
            seconds = (time.perf_counter() - t0) / len(alive)
            for m, st in zip(alive, stats, strict=True):
                metrics = eval_metrics(st)
                m.best_success = max(m.best_success, metrics["eval/success_rate"])
                metrics["eval/best_success_rate"] = m.best_success
                m.eval_seconds += seconds
                m.tracker.log_metrics(metrics, at)
            rates = [eval_metrics(st)["eval/success_rate"] for st in stats]
            last_eval = "eval success " + " ".join(f"{r:.2f}" for r in rates)
            next_eval += s.eval_every
        out = runner.iterate()
        steps = runner.global_steps
        bad = [k for k, x in enumerate(out) if not all(math.isfinite(v) for v in x.values())]
        for k in bad:
            m = alive[k]
            shown = ", ".join(f"{key}={v}" for key, v in out[k].items())
            m.status = "FAILED"
            m.error = FloatingPointError(f"{m.name} ({m.run_dir}): non-finite loss at step {steps} ({shown})")
            log.error("%s; it ends FAILED, the others go on", m.error)
        if bad:
            if len(bad) == len(alive):
                alive = []
                break
            runner.remove(bad)
            out = [x for k, x in enumerate(out) if k not in bad]
            alive = [m for k, m in enumerate(alive) if k not in bad]
            progress.runs = len(alive)
        for m, x in zip(alive, out, strict=True):
            m.losses.append(x)
        if steps >= next_log:
            now = time.perf_counter()
            fps = (steps - steps_window) / max(now - t_window, 1e-9)
            # The heartbeat's rate is the one since this process took the run on, evaluations
            # included (what an ETA needs; a window's rate swings with evaluations and start-up).
            since_start = (steps - steps_start) / max(now - t_start, 1e-9)
            for m, extra in zip(alive, runner.log_metrics(), strict=True):
                keys = sorted({k for x in m.losses for k in x})  # an iteration may report none
                metrics = {k: float(np.mean([x[k] for x in m.losses if k in x])) for k in keys}
                metrics.update(extra)
                metrics["train/fps"] = fps
                m.tracker.log_metrics(metrics, steps)
                m.losses = []
                _heartbeat(m, steps, since_start)
            t_window, steps_window = time.perf_counter(), steps
            next_log += s.log_every
        if steps >= next_ckpt:
            for k, m in enumerate(alive):
                m.tracker.flush()
                _save(m, runner, k, (next_log, next_eval, next_ckpt + s.checkpoint_every))
            next_ckpt += s.checkpoint_every
        progress.update(steps, last_eval)
    progress.close()
    # Stop the runner first (async workers would go on updating the weights), so that the
    # final evaluation, the final checkpoint and result.json all see the same policy.
    runner.close()
    if not alive:
        return

    # Final evaluation, with trajectories kept and plotted.
    t0 = time.perf_counter()
    stats = evaluate_run_policies(
        [runner.eval_policy(k) for k in range(len(alive))], s, record=s.eval_trajectories
    )
    seconds = (time.perf_counter() - t0) / len(alive)
    for k, (m, st) in enumerate(zip(alive, stats, strict=True)):
        try:
            _finish(m, st, runner, k, (next_log, next_eval, next_ckpt), seconds, t_start)
        except Exception as err:  # this member's files or tracker: the others still finish
            log.exception("%s: the final evaluation's files could not be written", m.name)
            m.status, m.error = "FAILED", err


def _finish(
    m: _Member, st: Any, runner: Runner, k: int, nxt: tuple, eval_seconds: float, t_start: float
) -> None:
    """Member k's final metrics, checkpoint, artifacts and result.json."""
    params = m.s.params
    final = eval_metrics(st)
    m.best_success = max(m.best_success, final["eval/success_rate"])
    final["eval/best_success_rate"] = m.best_success
    m.eval_seconds += eval_seconds
    m.tracker.log_metrics(final, runner.global_steps)
    _save(m, runner, k, nxt, finished=True)
    m.tracker.log_artifact(m.run_dir / "checkpoints" / CHECKPOINT_NAME, "checkpoints")
    if params is not None:  # trajectories and their plot: the UAV simulator's
        _save_final_artifacts(st, params, m.s, m.run_dir, m.tracker)
    wall = time.perf_counter() - t_start
    timing = {
        "wall_s": round(wall, 2),
        "eval_s": round(m.eval_seconds, 2),
        "tracking_s": round(m.tracker.seconds, 2),
        "steps": runner.global_steps,
    }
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
    )
    _heartbeat(m, runner.global_steps, (runner.global_steps - m.start_steps) / max(wall, 1e-9), force=True)
    m.status, m.result = "FINISHED", final


class _TimedTracker:
    """Wraps a tracker and adds up the time spent in it (reported in result.json)."""

    def __init__(self, inner: Tracker):
        self.inner, self.seconds = inner, 0.0
        self.run_id = inner.run_id

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.inner, name)
        if not callable(attr):
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def _save_final_artifacts(
    stats: EpisodeStats, params: NavParams, s: Settings, run_dir: Path, tracker: Tracker
) -> None:
    """Trajectories (npz) and a Fig. 5-style plot of the first few evaluation episodes."""
    if not stats.trajectories:
        return
    path = run_dir / "final_trajectories.npz"
    np.savez_compressed(
        path,
        **{f"episode_{k}": t for k, t in enumerate(stats.trajectories)},
        success=stats.success[: len(stats.trajectories)],
    )
    tracker.log_artifact(path, "evaluation")
    # Episode k of the evaluation ran env k's first task (k < eval.episodes envs, seeded eval.seed + k).
    shown = min(len(stats.trajectories), 4)
    env = UavNavVectorEnv(s.eval_episodes, preset=params, reward=s.reward)
    env.reset(seed=s.eval_seed)
    for k in range(shown):
        outcome = "success" if stats.success[k] else ("crash" if stats.crash[k] else "no success")
        fig, _ = plot_trajectory(
            env.scenario(k), stats.trajectories[k], params, title=f"episode {k}: {outcome}"
        )
        png = run_dir / f"trajectory_{k}.png"
        fig.savefig(png, dpi=90)
        plt.close(fig)
        tracker.log_artifact(png, "evaluation")
