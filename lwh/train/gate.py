"""A population gate: jobs that each come through their own call of :func:`lwh.train.train`
(a launcher's job runner, such as Hydra's ``run_job`` with run.py's task) trained together as
one population that was planned beforehand (:func:`lwh.train.plan`).

:func:`train_gated` opens the gate for one group of jobs: it starts each job's call in a
thread of its own, one after another, and the next only once this one waits in the gate (its
``train`` reached it) or has returned without reaching it. When every call is in, the members
train as one population on the calling thread (the main thread: Ctrl-C and SIGTERM reach it),
and the calls are then released in reverse order, each finished before the next is released:
what each call set up around ``train`` (Hydra's config, working directory and ``env_set``)
unwinds as nested calls would. Each ``train`` returns its own member's result or raises its
error. A job the plan settled (finished before, training elsewhere, a bad config) is answered
at once, on the calling thread.

``train`` asks :func:`answer` first: a call the gate does not know (another thread, another
run directory, no gate open) trains as it would without one.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lwh.train.jobs import Member, Outcome
from lwh.train.population import train_planned

__all__ = ["Gated", "answer", "train_gated"]


@dataclass
class Gated:
    """One job of a gated group: its run directory (what its ``train`` call names), what the
    plan made of it (a member to train, or the outcome of a job that need not train) and the
    call that runs it. ``returned`` / ``raised`` are the call's; ``answer`` is what its
    ``train`` got (None: it never asked)."""

    run_dir: Path
    planned: Member | Outcome
    call: Callable[[], Any]
    returned: Any = None
    raised: BaseException | None = None
    answer: Outcome | None = None
    arrived: bool = False  # its train() waits in the gate
    _asked: bool = False
    _ready: threading.Event = field(default_factory=threading.Event)  # arrived, or the call ended
    _released: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def _run(self) -> None:
        try:
            self.returned = self.call()
        except BaseException as err:  # a thread's end: the caller decides what it means
            self.raised = err
        finally:
            self._ready.set()


class _Gate:
    """The open gate: which thread runs which job, and whether the group was stopped."""

    def __init__(self) -> None:
        self.jobs: dict[threading.Thread, Gated] = {}
        self.lock = threading.Lock()
        self.stopped: BaseException | None = None


_open: _Gate | None = None  # the gate open in this process (train_gated sets it)


def answer(run_dir: Path | None) -> Outcome | None:
    """What the open gate answers the calling thread's ``train(..., run_dir)``: its planned
    outcome (a settled job, at once), or its member's outcome once the population trained
    (a member: this waits); None when the gate does not know the call (no gate open, another
    thread, another run directory, or its job already asked)."""
    gate = _open
    if gate is None or run_dir is None:
        return None
    job = gate.jobs.get(threading.current_thread())
    if job is None or job._asked or Path(run_dir).resolve() != job.run_dir.resolve():
        return None
    job._asked = True
    if isinstance(job.planned, Outcome):
        job.answer = job.planned
        return job.answer
    with gate.lock:
        if gate.stopped is not None:  # the group was stopped before this call came in
            job.answer = Outcome("KILLED", job.planned.run_dir, error=gate.stopped)
            return job.answer
        job.arrived = True
    job._ready.set()
    job._released.wait()
    return job.answer


def train_gated(jobs: list[Gated], launch_dir: Path, label: str | None = None) -> None:
    """Run each job's call, the members' calls each in a thread of its own, and train the
    members whose ``train`` came in as one population here (see the module's docstring). Sets
    each job's ``returned``, ``raised`` and ``answer``.

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM while the calls come in or the population trains
            (the members end KILLED, each call is answered so and finished first).
        RuntimeError: a gate is already open in this process.
    """
    global _open
    if _open is not None:
        raise RuntimeError("a population gate is already open in this process")
    gate = _open = _Gate()
    started: list[Gated] = []
    try:
        for job in jobs:
            if isinstance(job.planned, Outcome):  # answered at once: no thread needed
                gate.jobs[threading.current_thread()] = job
                try:
                    job._run()
                finally:
                    del gate.jobs[threading.current_thread()]
                if isinstance(job.raised, KeyboardInterrupt):
                    raise job.raised
                continue
            job._thread = threading.Thread(target=job._run, name=f"job {job.run_dir.name}", daemon=True)
            gate.jobs[job._thread] = job
            started.append(job)
            job._thread.start()
            job._ready.wait()  # in the gate, or returned without reaching it
        members = [j for j in started if j.arrived]
        if members:
            try:
                train_planned([j.planned for j in members], launch_dir, label)  # type: ignore[misc]
            finally:
                for j in members:
                    j.answer = j.planned.outcome()  # type: ignore[union-attr]
    except BaseException as err:
        with gate.lock:
            gate.stopped = err
        raise
    finally:
        for job in reversed(started):  # nested calls unwind innermost first
            if job.arrived and job.answer is None:  # stopped before the population trained
                assert isinstance(job.planned, Member)
                job.answer = Outcome("KILLED", job.planned.run_dir, error=gate.stopped)
            job._released.set()
            assert job._thread is not None
            job._thread.join()
        _open = None
