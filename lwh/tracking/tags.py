"""Every MLflow tag a run of this project carries, named once (as ``mlflow.utils.mlflow_tags``
names MLflow's own), and the heartbeat record ``lwh.progress`` holds.

Training writes these tags; ``experiments status``, ``experiments adopt``, the analysis and
a re-run sweep read them. Their values are the interface: renaming a tag's string orphans
every run already in a store (``tests/test_run_keys_stable.py`` guards the run keys).
"""

from __future__ import annotations

import json
import math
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
#: How :data:`FAILURE_TAG` begins on a run whose process died (killed -9, by the OOM killer,
#: a scheduler's memory limit), as the launcher that saw it die ends it: such a run resumes
#: from its checkpoint when its sweep runs again.
PROCESS_DIED = "its process died: "
#: A resumed run's earlier failure tag (its process died; the run went on after).
EARLIER_FAILURE_TAG = "lwh.earlier_failure"
#: The run's place in its population, ``<k>/<n>``.
POPULATION_TAG = "population"
#: The job's Hydra overrides, space-separated (:func:`split_overrides` reads them back).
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
#: What the store could not be made to record after retries (an input dataset, say): the run
#: trained on, with a WARNING; the value names each such record, ``; ``-separated.
UNRECORDED_TAG = "tracking.unrecorded"

# -- tuning (``hydra/sweeper=optuna``) -------------------------------------------------------

#: A trial's (and its study's parent run's) Optuna study name.
STUDY_TAG = "lwh.study"
#: A trial's number in its study.
TRIAL_TAG = "lwh.trial"
#: ``parent`` on a study's MLflow parent run.
STUDY_ROLE_TAG = "lwh.study_role"
#: MLflow's own tag that makes a run the child of another (the UI nests it there).
PARENT_RUN_TAG = "mlflow.parentRunId"
#: A trial's state as its study holds it: COMPLETE, PRUNED, FAIL (Optuna's names).
TRIAL_STATE_TAG = "optuna.trial_state"
#: A completed trial's objective value.
TRIAL_VALUE_TAG = "optuna.value"
#: Why a trial's run was stopped early by the study's pruner (the step and the value).
PRUNED_TAG = "lwh.pruned"
#: On a study's parent run: the trials its last command asked for, the best trial's number
#: and params (JSON), and the count of trials by state (JSON).
N_TRIALS_TAG = "optuna.n_trials"
BEST_TRIAL_TAG = "optuna.best_trial"
BEST_PARAMS_TAG = "optuna.best_params"
TRIAL_COUNTS_TAG = "optuna.trials"

#: The prefix of the project's own run tags (the key and the sweep's: a resumed run has
#: those of its new sweep set).
LWH_TAG_PREFIX = "lwh."


#: The fields of :class:`Progress`, in the order training writes them.
_PROGRESS_FIELDS = ("steps", "total", "fps", "time", "start_steps")


@dataclass(frozen=True)
class Progress:
    """A run's heartbeat: what ``lwh.progress`` holds.

    Training writes every field. A field read back as None was not in the tag, or was not a
    number there: heartbeats written before ``start_steps`` was recorded lack it, and the
    readers treat each missing field on its own (no ``time``: judge the run by its start).

    Attributes:
        steps: env steps done.
        total: env steps the run trains for (``train.total_steps``).
        fps: env steps per second since this process took the run on (evaluations included).
        time: unix time of the beat, whole seconds (never later than the beat).
        start_steps: the env steps done when this process took the run on (0 at a start, more
            after a resume): ``fps`` counts from there.
    """

    steps: int | None = None
    total: int | None = None
    fps: float | None = None
    time: int | None = None
    start_steps: int | None = None

    def to_tag(self) -> str:
        """The tag's value: JSON with the keys in the order training has always written them,
        ``fps`` rounded to one decimal and ``time`` an int; a field that is None is left out."""
        record: dict[str, Any] = {}
        for name in _PROGRESS_FIELDS:
            value = getattr(self, name)
            if value is not None:
                record[name] = round(float(value), 1) if name == "fps" else int(value)
        return json.dumps(record)

    def as_dict(self) -> dict[str, Any]:
        """The fields that are not None, by name, in the tag's order."""
        return {name: getattr(self, name) for name in _PROGRESS_FIELDS if getattr(self, name) is not None}

    @classmethod
    def parse(cls, text: str | None) -> Progress | None:
        """The heartbeat in a tag's value; None where there is none (no tag, not JSON, not a
        JSON object). A field missing from the object, or not a number there, is None."""
        if not text:
            return None
        try:
            record = json.loads(text)
        except ValueError:
            return None
        if not isinstance(record, dict):
            return None
        return cls(
            steps=_number(record.get("steps"), int),
            total=_number(record.get("total"), int),
            fps=_number(record.get("fps"), float),
            time=_number(record.get("time"), int),
            start_steps=_number(record.get("start_steps"), int),
        )


def _number(value: Any, kind: type) -> Any:
    """``value`` as ``kind`` (int: truncated from a float), None if it is not a number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if kind is int:
        return int(value) if math.isfinite(value) else None
    return float(value)


def split_overrides(text: str) -> list[str]:
    """The overrides of an :data:`OVERRIDES_TAG`, each as Hydra's parser takes it: split at
    the spaces outside quotes, the quotes kept; a backslash inside quotes escapes the next
    character (Hydra's ``'a\\'b'``), which shell splitting does not allow."""
    out: list[str] = []
    cur: list[str] = []
    quote = None
    i = 0
    while i < len(text):
        ch = text[i]
        if quote is not None:
            cur.append(ch)
            if ch == "\\" and i + 1 < len(text):
                cur.append(text[i + 1])
                i += 1
            elif ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
            cur.append(ch)
        elif ch == " ":
            if cur:
                out.append("".join(cur))
                cur = []
        else:
            cur.append(ch)
        i += 1
    if cur:
        out.append("".join(cur))
    return out


# -- population-based training (lwh.train.pbt) ---------------------------------------------------
#: A member's lineage: JSON, the newest entries that fit 5000 characters.
LINEAGE_TAG = "pbt.lineage"
