"""Where a study lives and what it is called: the same command finds the same study again.

The study is stored in an RDB. By default that is ``optuna.db`` next to the MLflow sqlite
store (``sqlite:///<launch dir>/optuna.db`` for the default store); a team that shares a
tracking server gives its database's URL in ``hydra.sweeper.storage``. The default name is
the preset's (or ``study``) and a digest of what defines the study: the command line's
settings, the search space, the objective and the sampler. Running the same command again
continues that study; changing any of them starts another.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from lwh.tracking.runs import sqlite_path

log = logging.getLogger(__name__)

#: The study's file next to an sqlite MLflow store.
STUDY_DB = "optuna.db"


def default_storage(tracking_uri: str, launch_dir: Path) -> str:
    """``sqlite:///<dir>/optuna.db`` beside the MLflow sqlite store; beside the launch
    directory for any other store (a server: give ``hydra.sweeper.storage`` to share it)."""
    path = sqlite_path(tracking_uri)
    where = path.parent if path is not None else launch_dir
    if path is None:
        log.info(
            "the MLflow store %s is not an sqlite file: the study is stored in %s (set "
            "hydra.sweeper.storage to share it, e.g. the team database's URL)",
            tracking_uri,
            where / STUDY_DB,
        )
    return f"sqlite:///{(where / STUDY_DB).resolve()}"


def study_name(preset: str | None, arguments: Sequence[str], defines: Mapping[str, Any]) -> str:
    """``<preset>-<12 hex digits>``: the digest of the command line's settings (in order,
    ``hydra.*`` aside) and of ``defines`` (space, objective, sampler, pruner)."""
    kept = [a for a in arguments if not a.startswith(("hydra.", "hydra/", "sweep."))]
    blob = json.dumps({"args": kept, **defines}, sort_keys=True, default=str)
    return f"{preset or 'study'}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}"
