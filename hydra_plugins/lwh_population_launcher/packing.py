"""The population launcher's packing: groups of runs (populations, as
:mod:`lwh.train.grouping` forms them) onto the launcher's processes, or onto the cores of a
SLURM job. A group split here trains as two populations; a PBT population stays whole."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def pack(
    groups: list[list[Any]], per_slot: int, whole: Callable[[list[Any]], bool] | None = None
) -> list[list[list[Any]]]:
    """Groups packed ``per_slot`` at a time (a job of that many cores), each pack filled
    (:func:`fill`) to its ``per_slot`` groups where it has fewer.

    Raises:
        ValueError: ``per_slot`` below 1.
    """
    if per_slot < 1:
        raise ValueError(f"hydra.launcher.submitit.cpus_per_task={per_slot} must be >= 1")
    return [fill(groups[j : j + per_slot], per_slot, whole) for j in range(0, len(groups), per_slot)]


def fill(
    groups: list[list[Any]], slots: int, whole: Callable[[list[Any]], bool] | None = None
) -> list[list[Any]]:
    """Halve the largest group while there are fewer groups than ``slots`` (each slot a
    process or a core); the groups come back in the order of their first items. Of groups
    equally large, one not halved yet goes first (halves queue behind the others): one
    group of 5 over 4 slots is ``[2], [1], [1], [1]``. A group ``whole`` says must stay
    whole (a population that trains by PBT) is never halved."""
    # Positions (group, index) stand in for the items, which need not compare.
    queue = [[(n, k) for k in range(len(group))] for n, group in enumerate(groups)]
    kept = {n for n, group in enumerate(groups) if whole is not None and whole(group)}
    while len(queue) < slots:
        largest = max((q for q in queue if q[0][0] not in kept), key=len, default=[])
        if len(largest) < 2:
            break
        half = (len(largest) + 1) // 2
        queue.remove(largest)
        queue += [largest[:half], largest[half:]]
    return [[groups[n][k] for n, k in part] for part in sorted(queue, key=lambda part: part[0])]
