"""What training takes and gives: a :class:`Job` (a composed config and where it writes), an
:class:`Outcome` (how its run ended), and a :class:`Member`: a job prepared to train, as the
loop and its hooks drive it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from lwh.config import Settings
from lwh.runlock import RunLock
from lwh.train.member_checkpoint import MemberCheckpoint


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
class Member:
    """A run of a population, prepared (validated, its checkpoint found) and then trained."""

    job: Job
    s: Settings
    flat: dict[str, Any]
    run_dir: Path
    ckpt: MemberCheckpoint | None
    name: str = ""
    key: str = ""  # the run key (lwh.identity.run_key)
    skipped: str = ""  # see Outcome.skipped
    lock: RunLock | None = None
    last_beat: float = -math.inf
    start_steps: int = 0  # env steps done before this process (a resumed run)
    tracker: Any = None
    losses: list[dict[str, float]] = field(default_factory=list)
    eval_seconds: float = 0.0
    best_success: float = -math.inf  # the best evaluation so far (POfD's Table I entry)
    resumed_on: list[str] = field(default_factory=list)  # the machines it was resumed on, in order
    #: Population-based training: each time it copied another member (``lwh.train.pbt``).
    lineage: list[dict[str, Any]] = field(default_factory=list)
    status: str = "FAILED"
    error: BaseException | None = None
    result: dict[str, float] | None = None
    ckpt_path: Path | None = None  # the file ``ckpt`` was read from (a launcher's worker rereads it)

    @property
    def resume_point(self) -> tuple:
        """Where it resumes (members of a population resume together)."""
        return () if self.ckpt is None else self.ckpt.resume_point

    def outcome(self) -> Outcome:
        """How it ended, as a launcher reports it."""
        return Outcome(self.status, self.run_dir, self.result, self.error, skipped=self.skipped)
