"""What the population launcher's fork server imports once, before it forks any worker:
torch, MLflow and the training code (about 3 s of imports a spawned worker pays itself).

A failure here only costs that time: each worker then imports what it needs and reports the
error in its own jobs, as a spawned worker would."""

from __future__ import annotations

import importlib
import logging

MODULES = (
    "lwh.train",
    "lwh.tracking.mlflow_tracker",
    "hydra_plugins.lwh_population_launcher.population_launcher",
)

try:
    for _name in MODULES:
        importlib.import_module(_name)
except Exception as err:  # any failure: the workers import it themselves
    logging.getLogger(__name__).warning(
        "the fork server could not preload the training code (%s: %s); each worker imports it",
        type(err).__name__,
        err,
    )
