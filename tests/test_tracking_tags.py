"""lwh.tracking.tags: the tag names are the stores' interface (exact strings, each once), and
Progress writes exactly the heartbeat JSON training has always written and reads old and bad
values as the readers did."""

from __future__ import annotations

import json

import pytest

from lwh.tracking import tags
from lwh.tracking.tags import Progress


def test_every_tag_keeps_its_string():
    names = {k: v for k, v in vars(tags).items() if k.endswith("_TAG")}
    assert names == {
        "RUN_KEY_TAG": "lwh.run_key",
        "SWEEP_TAG": "lwh.sweep",
        "VARIANT_TAG": "lwh.variant",
        "CELL_TAG": "lwh.cell",
        "SWEEP_ARGS_TAG": "lwh.sweep_args",
        "PROGRESS_TAG": "lwh.progress",
        "RUN_DIR_TAG": "run_dir",
        "FAILURE_TAG": "failure",
        "EARLIER_FAILURE_TAG": "lwh.earlier_failure",
        "POPULATION_TAG": "population",
        "OVERRIDES_TAG": "hydra.overrides",
        "GIT_COMMIT_TAG": "git.commit",
        "GIT_DIRTY_TAG": "git.dirty",
        "RESUMED_TAG": "resumed",
        "MACHINE_TAG": "host.machine",
        "RESUMED_ON_TAG": "host.resumed_on",
        "CPUS_TAG": "host.cpus",
        "PLATFORM_TAG": "host.platform",
        "PYTHON_TAG": "host.python",
        "RETIRED_TAG": "lwh.retired",
        "COPIED_FROM_TAG": "lwh.copied_from",
        "EARLIER_COPY_TAG": "lwh.copied_from_earlier",
        "OUTAGES_TAG": "tracking.outages",
        "BUFFERED_MAX_TAG": "tracking.buffered_max",
        "DROPPED_POINTS_TAG": "tracking.dropped_points",
        "UNRECORDED_TAG": "tracking.unrecorded",
        "STUDY_TAG": "lwh.study",
        "TRIAL_TAG": "lwh.trial",
        "STUDY_ROLE_TAG": "lwh.study_role",
        "PARENT_RUN_TAG": "mlflow.parentRunId",
        "TRIAL_STATE_TAG": "optuna.trial_state",
        "TRIAL_VALUE_TAG": "optuna.value",
        "PRUNED_TAG": "lwh.pruned",
        "N_TRIALS_TAG": "optuna.n_trials",
        "BEST_TRIAL_TAG": "optuna.best_trial",
        "BEST_PARAMS_TAG": "optuna.best_params",
        "TRIAL_COUNTS_TAG": "optuna.trials",
        "LINEAGE_TAG": "pbt.lineage",
    }


def test_the_old_homes_of_tag_names_still_import_the_same_strings():
    from experiments.from_export import EARLIER_COPY_TAG
    from lwh.machine import MACHINE_TAG, RESUMED_ON_TAG
    from lwh.tracking.copy import COPIED_FROM_TAG
    from lwh.tracking.previous import RUN_KEY_TAG

    assert (MACHINE_TAG, RESUMED_ON_TAG) == (tags.MACHINE_TAG, tags.RESUMED_ON_TAG)
    assert (COPIED_FROM_TAG, RUN_KEY_TAG, EARLIER_COPY_TAG) == (
        tags.COPIED_FROM_TAG,
        tags.RUN_KEY_TAG,
        tags.EARLIER_COPY_TAG,
    )


def test_machine_tags_are_named_by_the_constants():
    from lwh.machine import machine_tags

    assert sorted(machine_tags()) == sorted(
        [tags.MACHINE_TAG, tags.CPUS_TAG, tags.PLATFORM_TAG, tags.PYTHON_TAG]
    )


def _heartbeat_until_now(steps: int, total: int, fps: float, now: float, start_steps: int) -> str:
    """The tag as lwh/train.py's ``_heartbeat`` wrote it before Progress existed."""
    progress = {
        "steps": int(steps),
        "total": total,
        "fps": round(fps, 1),
        "time": int(now),
        "start_steps": start_steps,
    }
    return json.dumps(progress)


@pytest.mark.parametrize(
    ("steps", "total", "fps", "now", "start_steps"),
    [
        (0, 14_000_000, 0.0, 1_700_000_000.999, 0),
        (501_760, 14_000_000, 17_234.5678, 1_734_567_890.2, 250_880),
        (2000, 2000, 3.05, 1_700_000_001.0, 1000),
    ],
)
def test_to_tag_writes_what_training_wrote(steps, total, fps, now, start_steps):
    beat = Progress(steps=steps, total=total, fps=fps, time=int(now), start_steps=start_steps)
    assert beat.to_tag() == _heartbeat_until_now(steps, total, fps, now, start_steps)


def test_the_tag_exactly_and_back():
    beat = Progress(steps=501_760, total=14_000_000, fps=17_234.5678, time=1_734_567_890, start_steps=250_880)
    text = beat.to_tag()
    assert text == (
        '{"steps": 501760, "total": 14000000, "fps": 17234.6, "time": 1734567890, "start_steps": 250880}'
    )
    assert Progress.parse(text) == Progress(501_760, 14_000_000, 17_234.6, 1_734_567_890, 250_880)
    assert Progress.parse(text).to_tag() == text


def test_an_old_heartbeat_without_start_steps_reads_and_writes_back_unchanged():
    old = '{"steps": 5000, "total": 14000000, "fps": 812.3, "time": 1700000000}'
    beat = Progress.parse(old)
    assert beat == Progress(steps=5000, total=14_000_000, fps=812.3, time=1_700_000_000, start_steps=None)
    assert beat.as_dict() == {"steps": 5000, "total": 14_000_000, "fps": 812.3, "time": 1_700_000_000}
    assert beat.to_tag() == old


@pytest.mark.parametrize("text", [None, "", "not json", "5", "[1, 2]", '"text"', "{"])
def test_no_heartbeat_in_a_missing_or_unreadable_tag(text):
    assert Progress.parse(text) is None


def test_each_field_is_read_on_its_own():
    # What status's old reader did: each missing field falls back by itself.
    assert Progress.parse("{}") == Progress() and Progress().as_dict() == {}
    beat = Progress.parse('{"steps": 7, "total": "many", "fps": null, "time": 1.7e9, "start_steps": true}')
    assert beat == Progress(steps=7, total=None, fps=None, time=1_700_000_000, start_steps=None)
    assert beat.to_tag() == '{"steps": 7, "time": 1700000000}'
    assert Progress.parse('{"steps": 1, "total": 2, "fps": 3}').time is None
    assert Progress.parse('{"time": NaN}').time is None
