"""Job states from ``squeue`` where a SLURM site keeps no accounting.

submitit reads its jobs' states with ``sacct``, which fails on a cluster without accounting
(``AccountingStorageType=accounting_storage/none``: small sites, single-node clusters): it
then warns on every poll that the status "may be inaccurate". ``squeue --states=all``
knows every job the controller still holds, running or ended (for ``MinJobAge`` seconds
after its end, 300 by default): enough for a launcher that polls every few seconds. Where
accounting is off, :func:`use_squeue_where_no_accounting` puts this watcher in submitit's
place; elsewhere submitit's own stays.
"""

from __future__ import annotations

import functools
import logging
import subprocess
from typing import Any

log = logging.getLogger(__name__)

#: squeue's fields, as submitit's ``sacct --parsable2`` names them.
FIELDS = ("JobID", "State", "NodeList")


@functools.cache
def accounting_enabled() -> bool | None:
    """Whether this SLURM controller keeps accounting (None: ``scontrol`` gave no answer)."""
    try:
        out = subprocess.run(["scontrol", "show", "config"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    for line in out.stdout.splitlines():
        key, _, value = line.partition("=")
        if key.strip() == "AccountingStorageType":
            return value.strip() not in ("accounting_storage/none", "(null)", "")
    return None


def squeue_watcher(delay_s: int = 60) -> Any:
    """A submitit ``SlurmInfoWatcher`` that reads ``squeue --states=all``."""
    from submitit.slurm.slurm import SlurmInfoWatcher

    class SqueueInfoWatcher(SlurmInfoWatcher):
        """submitit's watcher with ``squeue`` for ``sacct`` (same parsed form)."""

        def _make_command(self) -> list[str] | None:
            to_check = {x.split("_")[0] for x in self._registered - self._finished}
            if not to_check:
                return None
            return ["squeue", "--states=all", "--array", "-o", "%i|%T|%N", "-j", ",".join(sorted(to_check))]

        def read_info(self, string: bytes | str) -> dict[str, dict[str, str]]:
            text = string.decode() if isinstance(string, bytes) else string
            lines = text.splitlines()
            if len(lines) < 2:
                return {}
            header = "|".join(FIELDS)
            return super().read_info("\n".join([header, *lines[1:]]))

    return SqueueInfoWatcher(delay_s=delay_s)


def use_squeue_where_no_accounting() -> bool:
    """Put :func:`squeue_watcher` in submitit's place if this cluster keeps no accounting;
    whether it did."""
    from submitit.slurm.slurm import SlurmJob

    if accounting_enabled() is not False:
        return False
    if type(SlurmJob.watcher).__name__ != "SqueueInfoWatcher":
        SlurmJob.watcher = squeue_watcher(delay_s=SlurmJob.watcher._delay_s)
        log.info("SLURM keeps no accounting here: job states come from squeue, not sacct")
    return True
