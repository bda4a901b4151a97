"""Every MLflow tag a run of this project carries, named once (as ``mlflow.utils.mlflow_tags``
names MLflow's own), and the heartbeat record ``lwh.progress`` holds.

Training writes these tags; ``experiments status``, ``experiments adopt``, the analysis and
a re-run sweep read them. Their values are the interface: renaming a tag's string orphans
every run already in a store (``tests/test_run_keys_stable.py`` guards the run keys).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

# -- a run's place in a sweep ------------------------------------------------------------------

#: The run's key (``lwh.sweep.run_key`` of its config): what a re-run sweep finds it by.
RUN_KEY_TAG = "lwh.run_key"
#: The preset (sweep) the run belongs to.
SWEEP_TAG = "lwh.sweep"
#: The sweep setting: the command line's overrides besides the grid ("" for the preset as it is).
VARIANT_TAG = "lwh.variant"
#: The run's cell of the grid (its label, e.g. ``prior=senavo sigma_h=0.2 seed=0``).
CELL_TAG = "lwh.cell"
#: The sweep command's arguments, as a JSON list.
SWEEP_ARGS_TAG = "lwh.sweep_args"
#: The run's last heartbeat (:class:`Progress` as JSON).
PROGRESS_TAG = "lwh.progress"

# -- where and how it ran ------------------------------------------------------------------------

#: The run's directory (checkpoints, result.json, the run lock), absolute.
RUN_DIR_TAG = "run_dir"
#: A failed run's error message (at most 5000 characters).
FAILURE_TAG = "failure"
#: The run's place in its population, ``<k>/<n>``.
POPULATION_TAG = "population"
#: The job's Hydra overrides, space-separated.
OVERRIDES_TAG = "hydra.overrides"
#: The commit of the code that trained it ("unknown" outside a git checkout).
GIT_COMMIT_TAG = "git.commit"
#: Whether that checkout had uncommitted changes: "true", "false" or "unknown".
GIT_DIRTY_TAG = "git.dirty"
#: How often the run was resumed (a count, as text).
RESUMED_TAG = "resumed"
#: The machine a run started on: CPU, BLAS kernels, torch's kernels (``lwh.machine``).
MACHINE_TAG = "host.machine"
#: The machines a resumed run was resumed on, each once, in the order first seen.
RESUMED_ON_TAG = "host.resumed_on"
#: The CPUs the training process could use.
CPUS_TAG = "host.cpus"
#: ``platform.platform()`` of the training machine.
PLATFORM_TAG = "host.platform"
#: The Python version that trained it.
PYTHON_TAG = "host.python"

# -- what was done to the run later ----------------------------------------------------------

#: Why an interrupted run without a checkpoint was soft-deleted (its replacement starts anew).
RETIRED_TAG = "lwh.retired"
#: On a copy: ``<experiment>/<run id>`` (or ``export:<file>#<run id>``) of the run it copies.
COPIED_FROM_TAG = "lwh.copied_from"
#: On a restored run that was itself a copy: the original's :data:`COPIED_FROM_TAG`.
EARLIER_COPY_TAG = "lwh.copied_from_earlier"

# -- the tracking store's outages (``MlflowTracker``) ------------------------------------------

#: How many outages of the store the run lived through.
OUTAGES_TAG = "tracking.outages"
#: The most metric points buffered during them.
BUFFERED_MAX_TAG = "tracking.buffered_max"
#: Metric points dropped because the buffer was full.
DROPPED_POINTS_TAG = "tracking.dropped_points"

#: The prefix of the tags that place a run in a sweep (a resumed run has them set again).
SWEEP_PREFIX = "lwh."


@dataclass(frozen=True)
class Progress:
    """A run's heartbeat: what ``lwh.progress`` holds.

    Attributes:
        steps: env steps done.
        total: env steps the run trains for (``train.total_steps``).
        fps: env steps per second since this process took the run on (evaluations included).
        time: unix time of the beat, whole seconds (never later than the beat).
        start_steps: the env steps done when this process took the run on (0 at a start, more
            after a resume): ``fps`` counts from there. None in heartbeats written before it
            was recorded.
    """

    steps: int
    total: int
    fps: float
    time: int
    start_steps: int | None = None

    def to_tag(self) -> str:
        """The tag's value: JSON with the keys in the order training has always written them,
        ``fps`` rounded to one decimal and ``time`` an int (``start_steps`` left out if None)."""
        record: dict[str, Any] = {
            "steps": int(self.steps),
            "total": int(self.total),
            "fps": round(float(self.fps), 1),
            "time": int(self.time),
        }
        if self.start_steps is not None:
            record["start_steps"] = int(self.start_steps)
        return json.dumps(record)

    @classmethod
    def parse(cls, text: str | None) -> Progress | None:
        """The heartbeat in a tag's value; None where there is none or it is unreadable (not
        JSON, not an object, or ``steps``, ``total``, ``fps`` or ``time`` missing or not a
        number). A heartbeat from before ``start_steps`` was recorded has it None."""
        if not text:
            return None
        try:
            record = json.loads(text)
        except ValueError:
            return None
        if not isinstance(record, dict):
            return None
        try:
            start = record.get("start_steps")
            return cls(
                steps=int(record["steps"]),
                total=int(record["total"]),
                fps=float(record["fps"]),
                time=int(float(record["time"])),
                start_steps=None if start is None else int(start),
            )
        except (KeyError, TypeError, ValueError, OverflowError):
            return None
