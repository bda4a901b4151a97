"""Which runs train together as one population, decided here only: the population key (what
runs must share), the groups a plan forms of prepared members (at most ``max_members`` each;
an algorithm that does not share trains each run alone), and a PBT population brought back
to one resume point. The launchers' packing of groups onto processes and cores is theirs
(``hydra_plugins.lwh_population_launcher.packing``)."""

from __future__ import annotations

import json
import logging
from collections.abc import Hashable, Mapping, Sequence
from typing import Any

from lwh.algos import ALGOS
from lwh.checkpoint import PREVIOUS_NAME, CheckpointError
from lwh.runs.fields import MEMBER_FIELDS
from lwh.train.jobs import Member
from lwh.train.member_checkpoint import read_member_checkpoint

log = logging.getLogger(__name__)

# -- the key ----------------------------------------------------------------------------------

#: Config keys in which the members of one population may differ (besides where they resume).
MEMBER_KEYS = (*MEMBER_FIELDS, "train.resume_from")


def population_key(flat: Mapping[str, Any]) -> str:
    """What runs must share to train as one population: their flattened config without
    :data:`MEMBER_KEYS` and ``sweep.*`` (a stable string)."""
    kept = {k: v for k, v in flat.items() if k not in MEMBER_KEYS and not k.startswith("sweep.")}
    return json.dumps(kept, sort_keys=True, default=str)


def member_key(member: Member, index: int) -> Hashable:
    """What a prepared member is grouped by: its population key and where it resumes
    (members of a population resume together); a member of an algorithm that does not
    share (:meth:`lwh.algos.AlgoSpec.can_share`) gets a key of its own (``index``)."""
    key: tuple = (population_key(member.flat), member.resume_point)
    if not ALGOS[member.s.algo_name].can_share(member.s.algo):
        key += (index,)
    return key


def form_groups(keys: Sequence[Hashable | None], max_members: int) -> list[list[int]]:
    """Indices grouped by key (None: alone), at most ``max_members`` a group, each group in
    index order and the groups in order of their first index.

    Raises:
        ValueError: ``max_members`` below 1.
    """
    if max_members < 1:
        raise ValueError(f"hydra.launcher.max_members={max_members} must be >= 1")
    by_key: dict[Hashable, list[int]] = {}
    groups: list[list[int]] = []
    for i, key in enumerate(keys):
        if key is None:
            groups.append([i])
        else:
            by_key.setdefault(key, []).append(i)
    for group in by_key.values():
        groups += [group[j : j + max_members] for j in range(0, len(group), max_members)]
    return sorted(groups, key=lambda g: g[0])


def align_pbt(members: dict[int, Member]) -> None:
    """A PBT population must resume together. A kill while its members' checkpoints were
    being written leaves some a checkpoint interval ahead of the others: those resume from
    their previous checkpoint, at the others' step, where it is there (else the population
    resumes in parts, with a WARNING)."""
    by_key: dict[str, list[Member]] = {}
    for m in members.values():
        if m.ckpt is not None and m.s.pbt.interval:
            by_key.setdefault(population_key(m.flat), []).append(m)
    for group in by_key.values():
        steps = {m.resume_point[0] for m in group}
        if len(steps) < 2:
            continue
        target = min(steps)
        for m in group:
            if m.resume_point[0] == target:
                continue
            previous = m.run_dir / "checkpoints" / PREVIOUS_NAME
            try:
                state, path = read_member_checkpoint(previous) if previous.is_file() else (None, previous)
            except CheckpointError:
                state = None
            if state is not None and state.global_steps == target:
                log.info(
                    "%s: resumes from its previous checkpoint, at step %d, with its PBT population",
                    m.name,
                    target,
                )
                m.ckpt, m.ckpt_path = state, path
            else:
                log.warning(
                    "%s: its checkpoint is at step %d, its PBT population's at %d, and it has no "
                    "checkpoint at %d: the population resumes in parts",
                    m.name, m.resume_point[0], target, target,
                )  # fmt: skip
