"""Which run a log line is about, so that each member of a population gets its own lines in
its own ``run.log``.

A line about one run (or some) carries their run directories::

    log.info("%s: final ...", m.name, extra=about(m.run_dir))

A member's log file takes the lines about it (:class:`OwnLines`); a line about no run in
particular (a population's, a process's) goes to the launcher's log, with every other line.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

#: The attribute of a ``LogRecord`` that names the runs it is about (a tuple of directories).
RUNS_ATTR = "lwh_runs"


def _norm(run_dir: str | os.PathLike[str]) -> str:
    return str(Path(run_dir).resolve())


def about(*run_dirs: str | os.PathLike[str] | None) -> dict[str, tuple[str, ...]]:
    """``extra=`` for a log call about the runs in ``run_dirs`` (None entries ignored)."""
    return {RUNS_ATTR: tuple(_norm(d) for d in run_dirs if d is not None)}


class OwnLines(logging.Filter):
    """Passes the lines about any of ``run_dirs`` (a run's job directory and, when it resumes
    a run elsewhere, that run's directory), nothing else."""

    def __init__(self, run_dirs: Iterable[str | os.PathLike[str]] = ()):
        super().__init__()
        self.run_dirs = {_norm(d) for d in run_dirs}

    def add(self, run_dir: str | os.PathLike[str]) -> None:
        """Take the lines about ``run_dir`` too."""
        self.run_dirs.add(_norm(run_dir))

    def filter(self, record: logging.LogRecord) -> bool:
        """Whether ``record`` is about one of the runs."""
        return not self.run_dirs.isdisjoint(getattr(record, RUNS_ATTR, ()))
