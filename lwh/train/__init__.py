"""Training: ``train(cfg)`` trains one run from a composed config to a tracked, checkpointed
result; ``train_population(jobs)`` trains several, as populations (one code path: a single run
is a population of one).

Who owns what: :mod:`~lwh.train.jobs` (a job, its outcome, a prepared member),
:mod:`~lwh.train.plan` (each job validated, its earlier runs looked up and its checkpoint
found, once; populations formed), :mod:`~lwh.train.reuse` (what a sweep does with a key's
earlier runs), :mod:`~lwh.train.population` (locks, tracked runs, runner, signals),
:mod:`~lwh.train.loop` and :mod:`~lwh.train.hooks` (the loop and what it does on schedules),
:mod:`~lwh.train.tracked` (tags, heartbeat), :mod:`~lwh.train.uav_artifacts` (what the
simulator adds at the end), :mod:`~lwh.train.gate` (planned populations whose jobs each come
through their own ``train`` call: a launcher's).
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from lwh.config import ConfigError
from lwh.train.gate import Gated, answer, train_gated
from lwh.train.jobs import Job, Member, Outcome
from lwh.train.plan import Plan, plan, prepare
from lwh.train.population import Terminated, run_population, train_planned

__all__ = [
    "ConfigError",
    "Gated",
    "Job",
    "Member",
    "Outcome",
    "Plan",
    "Terminated",
    "plan",
    "prepare",
    "run_population",
    "train",
    "train_gated",
    "train_planned",
    "train_population",
]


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

    Under a population gate (:func:`train_gated`: a launcher that planned this job) the call
    waits for its population to train and answers with its own member's outcome.

    Returns:
        The final evaluation's metrics (of the earlier run, if it was skipped as finished).

    Raises:
        ConfigError: a bad setting (nothing was written); the run's error if it failed;
        KeyboardInterrupt if it was interrupted.
    """
    outcome = answer(run_dir)
    if outcome is None:
        (outcome,) = train_population([Job(cfg, run_dir, list(overrides or []), reuse)], launch_dir)
    from lwh.tune.prune import Pruned

    if outcome.error is not None and not isinstance(outcome.error, Pruned):
        raise outcome.error  # (a pruned trial's run ended as its study's pruner said: no error)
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
    planned = plan(jobs, launch_dir)
    outcomes = dict(planned.settled)
    for group in planned.populations:
        outcomes.update(
            zip(group, train_planned([planned.members[i] for i in group], launch_dir, label), strict=True)
        )
    return [outcomes[i] for i in range(len(jobs))]
