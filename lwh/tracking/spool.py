"""Metric points that the tracking store has not taken yet, kept on disk in the run's
directory, so that a run killed during an outage loses none of them.

The file is append-only JSON lines, one point a line (``[key, value, timestamp, step]``), and
belongs to one MLflow run (its id is in the file's name). It is written only while points
wait for the store, and removed once the store has all of them. A run resumed in another
process reads it back and writes what the store lacks: the tracker knows the last step the
store holds of each metric, and points of a metric are written in step order, so a spooled
point at or below that step is already there and is dropped (each point lands once).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from mlflow.entities import Metric

log = logging.getLogger(__name__)

#: The spool of run ``<id>`` is ``<run dir>/tracking_spool.<id>.jsonl``.
SPOOL_PREFIX = "tracking_spool."


def spool_path(run_dir: Path, run_id: str) -> Path:
    """Where the spool of MLflow run ``run_id`` lives in ``run_dir``."""
    return Path(run_dir) / f"{SPOOL_PREFIX}{run_id}.jsonl"


class MetricSpool:
    """The on-disk copy of one run's unwritten metric points."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def append(self, points: Sequence[Metric]) -> None:
        """Add ``points`` at the end, flushed to the OS (a ``kill -9`` of this process
        loses none of them; a power cut may)."""
        if not points:
            return
        lines = "".join(json.dumps([m.key, m.value, m.timestamp, m.step]) + "\n" for m in points)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(lines)
            f.flush()
            os.fsync(f.fileno())

    def read(self, logged_up_to: dict[str, int]) -> list[Metric]:
        """The spooled points the store does not hold yet: those above ``logged_up_to[key]``
        (the last step the store holds of each key), in the order they were logged. A last
        line cut short by a kill is skipped, with a WARNING."""
        if not self.path.is_file():
            return []
        points: list[Metric] = []
        for n, line in enumerate(self.path.read_text().splitlines(), 1):
            try:
                key, value, timestamp, step = json.loads(line)
            except ValueError:
                log.warning("%s: line %d is not a metric point (cut short?); skipped", self.path, n)
                continue
            if int(step) > logged_up_to.get(key, -1):
                points.append(Metric(key, float(value), int(timestamp), int(step)))
        return points

    def clear(self) -> None:
        """Remove the file (the store holds every point)."""
        self.path.unlink(missing_ok=True)

    def exists(self) -> bool:
        """Whether points are spooled (the file is there)."""
        return self.path.is_file()


def spooled_steps(points: Iterable[Metric]) -> dict[str, int]:
    """The last step of each key in ``points``."""
    last: dict[str, int] = {}
    for m in points:
        last[m.key] = max(last.get(m.key, -1), m.step)
    return last
