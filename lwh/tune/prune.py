"""Pruning a study's trials while they train: each member that is a trial reports its
evaluations to its trial, and the study's pruner decides whether it goes on.

The sweeper gives each trial's job the study (``sweep.study``, ``sweep.trial``), its storage
(``sweep.storage``) and its pruner with the metric it judges (``sweep.pruner``, JSON:
``{"name": "median", "metric": "eval/success_rate", ...}``). A pruned member leaves the
population (its siblings go on exactly as before) and its run ends KILLED with the tag
``lwh.pruned``; the sweeper then tells the study the trial was PRUNED.
"""

from __future__ import annotations

import json
import logging
from typing import Any

log = logging.getLogger(__name__)


class Pruned(Exception):  # noqa: N818 - what happened to the run, as KeyboardInterrupt
    """A trial's run stopped by its study's pruner (its outcome's error)."""


def make_pruner(spec: dict[str, Any]) -> Any:
    """The Optuna pruner ``spec`` names (``name``: none, median, successive_halving; its
    options besides ``metric``)."""
    import optuna

    opts = {k: v for k, v in spec.items() if k not in ("name", "metric")}
    if spec["name"] == "median":
        return optuna.pruners.MedianPruner(**opts)
    if spec["name"] == "successive_halving":
        return optuna.pruners.SuccessiveHalvingPruner(**opts)
    return optuna.pruners.NopPruner()


class TrialReporter:
    """One member's trial: its evaluations reported, the pruner asked."""

    def __init__(self, storage: str, study_name: str, number: int, pruner: dict[str, Any]):
        import optuna

        self.metric = str(pruner.get("metric", "eval/success_rate"))
        study = optuna.load_study(study_name=study_name, storage=storage, pruner=make_pruner(pruner))
        trial_id = study._storage.get_trial_id_from_study_id_trial_number(
            study._storage.get_study_id_from_name(study_name), number
        )
        self.trial = optuna.trial.Trial(study, trial_id)
        self.number = number

    def report(self, metrics: dict[str, float], step: int) -> str | None:
        """Report this evaluation; why the trial is pruned (None: it goes on)."""
        if self.metric not in metrics:
            return None
        value = float(metrics[self.metric])
        self.trial.report(value, step)
        if self.trial.should_prune():
            return f"pruned at step {step}: {self.metric} {value:g}"
        return None


def reporter_for(settings: Any) -> TrialReporter | None:
    """The member's trial reporter, if it is a trial of a study with a pruner."""
    if not settings.sweep_study or not settings.sweep_pruner or settings.sweep_trial < 0:
        return None
    pruner = json.loads(settings.sweep_pruner)
    if pruner.get("name", "none") == "none":
        return None
    return TrialReporter(settings.sweep_storage, settings.sweep_study, settings.sweep_trial, pruner)
