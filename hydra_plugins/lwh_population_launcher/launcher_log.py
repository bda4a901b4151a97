"""The launcher's log file, ``<sweep dir>/multirun.log``: every line of the multirun, from
the launching process and from each process that trains a population (its workers, its
submitit jobs), each line with the process it came from. The lines about one run also go to
that run's own ``run.log`` (``lwh.tracking.runlog``); a population's shared lines are here only."""

import logging
from pathlib import Path

#: The file's name in the sweep directory.
LAUNCHER_LOG = "multirun.log"
#: Its lines: the time, the process, the logger, the level.
LAUNCHER_LOG_FORMAT = "[%(asctime)s][%(process)d][%(name)s][%(levelname)s] - %(message)s"


def attach_launcher_log(sweep_dir: str | Path) -> logging.Handler:
    """Append this process's log lines (all of them, the root logger's) to the sweep's
    launcher log from now on; the handler, for :func:`detach_launcher_log`. Hydra's
    ``configure_log`` removes it with the root's other handlers: attach it again after."""
    path = Path(sweep_dir).resolve() / LAUNCHER_LOG
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter(LAUNCHER_LOG_FORMAT))
    handler.setLevel(logging.INFO)
    logging.getLogger().addHandler(handler)
    return handler


def detach_launcher_log(handler: logging.Handler) -> None:
    """Stop writing to the launcher log (and close the file)."""
    logging.getLogger().removeHandler(handler)
    handler.close()
