"""What a member's checkpoint holds (:class:`MemberCheckpoint`), written by one function and
read by one: a run alone and a member of a population write the same file, and every place
that needs a resume point (planning, reuse, a launcher's worker, the loop) reads it here."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lwh.checkpoint import CheckpointError, find_checkpoint, load_checkpoint, save_checkpoint


@dataclass
class MemberCheckpoint:
    """One member's checkpoint.

    Attributes:
        runner: the runner's state of this member (``Runner.state_dict(k)``).
        next: the env steps at which the (log, eval, checkpoint) schedules are next due.
        config: the run's flattened config (a resume checks it: ``lwh.identity``).
        run_id: its MLflow run (resumed, not started anew); None without tracking.
        pending_losses: update metrics not yet logged (empty in a finished run's).
        best_success: the best evaluation so far.
        resumed_on: the machines it was resumed on, in order; None in a checkpoint written
            before these were recorded (the run's tag then says).
        pbt_lineage: each time it copied another member (``lwh.train.pbt``).
        finished: written at the run's end, after its final evaluation.
    """

    runner: dict[str, Any]
    next: tuple[int, int, int]
    config: dict[str, Any]
    run_id: str | None = None
    pending_losses: list[dict[str, float]] = field(default_factory=list)
    best_success: float = -math.inf
    resumed_on: list[str] | None = None
    pbt_lineage: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False

    @property
    def global_steps(self) -> int:
        """The env steps it was written at."""
        return int(self.runner["global_steps"])

    @property
    def resume_point(self) -> tuple[int, tuple[int, ...]]:
        """Where a run resumes from it: (env steps, the schedules' next points); the members
        of a population resume together."""
        return self.global_steps, tuple(self.next)

    def to_state(self) -> dict[str, Any]:
        """The file's contents (``lwh.checkpoint``'s plain values)."""
        state: dict[str, Any] = {
            "runner": self.runner,
            "next": tuple(self.next),
            "pending_losses": self.pending_losses,
            "config": self.config,
            "run_id": self.run_id,
            "best_success": self.best_success,
            "resumed_on": self.resumed_on,
        }
        if self.pbt_lineage:
            state["pbt_lineage"] = self.pbt_lineage
        if self.finished:
            state["finished"] = True
        return state

    @classmethod
    def from_state(cls, state: dict[str, Any], path: Path) -> MemberCheckpoint:
        """A member's checkpoint from a file's contents.

        Raises:
            CheckpointError: it lacks what a member's checkpoint holds (another kind of file).
        """
        missing = [k for k in ("runner", "next", "config") if k not in state]
        if missing or "global_steps" not in state.get("runner", {}):
            lacks = ", ".join(missing) or "runner.global_steps"
            raise CheckpointError(f"checkpoint {path} is not a training run's: it lacks {lacks}")
        return cls(
            runner=state["runner"],
            next=tuple(state["next"]),  # type: ignore[arg-type]
            config=state["config"],
            run_id=state.get("run_id"),
            pending_losses=list(state.get("pending_losses", [])),
            best_success=float(state.get("best_success", -math.inf)),
            resumed_on=list(state["resumed_on"]) if state.get("resumed_on") is not None else None,
            pbt_lineage=list(state.get("pbt_lineage", [])),
            finished=bool(state.get("finished", False)),
        )


def write_member_checkpoint(ckpt: MemberCheckpoint, run_dir: Path) -> Path:
    """Write ``ckpt`` as the run's ``checkpoints/last.pt`` (atomically, the one before kept as
    ``prev.pt``: :func:`lwh.checkpoint.save_checkpoint`)."""
    return save_checkpoint(ckpt.to_state(), run_dir / "checkpoints")


def read_member_checkpoint(path: Path) -> tuple[MemberCheckpoint, Path]:
    """The checkpoint at ``path`` (a damaged ``last.pt`` falls back to ``prev.pt``:
    :func:`lwh.checkpoint.load_checkpoint`) and the file it came from.

    Raises:
        CheckpointError: naming the file(s) that could not be read.
    """
    state, source = load_checkpoint(path)
    return MemberCheckpoint.from_state(state, source), source


def run_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint file in a run directory (``checkpoints/last.pt``, or ``prev.pt`` when a
    crash came between a save's two renames), else None."""
    try:
        return find_checkpoint(Path(run_dir) / "checkpoints")
    except FileNotFoundError:
        return None
