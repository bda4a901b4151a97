"""Run identity: which settings define a run, and whether a run is alive.

The one owner of

- the **run key** (:func:`run_key`): a hash of the flattened config without the settings that
  do not change what a run computes (:data:`KEY_EXCLUDED_PREFIXES`, :data:`KEY_EXCLUDED`),
  and without the later settings at their **neutral values** (:func:`neutral_values`);
- the **neutral values** themselves: a setting added after runs were first keyed declares,
  on its config dataclass field, the value that keeps the behaviour those runs had
  (``reward_scale: float = neutral(1.0)``); at that value it is left out of the key, so the
  earlier runs keep their keys and a re-run sweep still finds them. They are collected from
  the registered algorithms' config dataclasses (``algo.<field>``) and the config schema;
- the **config diff** (:func:`config_diff`) that resuming (:func:`check_resumable`) and
  ``experiments adopt`` both use, where a key an older record lacks counts as its neutral
  value;
- **liveness** (:func:`is_alive`): whether a process trains a run now.

Pure: no MLflow, Hydra or torch here. The algorithms are imported lazily, when the neutral
values are first needed (they import this module to declare them).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

from lwh.errors import ConfigError
from lwh.runlock import LOCK_NAME, STALE_S, is_locked
from lwh.runs.fields import MEMBER_FIELDS, NEUTRAL_METADATA, neutral, neutral_fields

__all__ = [
    "KEY_EXCLUDED",
    "KEY_EXCLUDED_PREFIXES",
    "MEMBER_FIELDS",
    "NEUTRAL_METADATA",
    "OPEN_STATUSES",
    "RESUMABLE_KEYS",
    "STALE_S",
    "ConfigError",
    "Difference",
    "check_resumable",
    "config_diff",
    "is_alive",
    "is_excluded",
    "neutral",
    "neutral_fields",
    "neutral_values",
    "run_key",
]

# -- the run key ----------------------------------------------------------------------------------

#: Config keys that do not change what a run computes, left out of its key: where it is
#: tracked, which sweep launched it, where it resumes from.
KEY_EXCLUDED_PREFIXES = ("tracking.", "sweep.")
KEY_EXCLUDED = ("train.resume_from", "engine.device")


def is_excluded(key: str) -> bool:
    """Whether a flattened config key is outside every run's key (tracking, sweep, resume)."""
    return key.startswith(KEY_EXCLUDED_PREFIXES) or key in KEY_EXCLUDED


def run_key(flat: Mapping[str, Any]) -> str:
    """A run's identity: a hash of its resolved, flattened config without the tracking,
    sweep and resume fields, and without the later settings at their neutral values
    (:func:`neutral_values`) (16 hex digits). Two runs with the same key compute the same
    thing."""
    neutrals = neutral_values()
    kept = {k: v for k, v in flat.items() if not is_excluded(k) and not (k in neutrals and v == neutrals[k])}
    blob = json.dumps(kept, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# -- neutral values -------------------------------------------------------------------------------


def _merge(into: dict[str, Any], found: Mapping[str, Any], where: str, origin: dict[str, str]) -> None:
    for key, value in found.items():
        if key in into and not (into[key] == value and type(into[key]) is type(value)):
            raise ValueError(
                f"{key} is declared neutral at {into[key]!r} by {origin[key]} and at {value!r} by {where}; "
                "a key has one neutral value: give the field another name in one of them"
            )
        into[key] = value
        origin.setdefault(key, where)


def neutral_values() -> dict[str, Any]:
    """Every setting's neutral value, ``{flattened key: value}``: the fields declared with
    :func:`neutral` in the registered algorithms' config dataclasses (``algo.<field>``,
    whichever algorithm declares it) and in the config schema (``lwh.config.ConfigSchema``).

    Raises:
        ValueError: two declarations of one key with different values.
    """
    from lwh.algos import ALGOS  # lazily: the algorithms import this module
    from lwh.schema import ConfigSchema

    out: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for name, spec in sorted(ALGOS.items()):
        _merge(out, neutral_fields(spec.defaults, "algo."), f"algo={name}", origin)
    _merge(out, neutral_fields(ConfigSchema), "the config schema", origin)
    return out


def neutral_values_of(algo: str) -> dict[str, Any]:
    """The neutral values a run of algorithm ``algo`` has: its config dataclass's
    (``algo.<field>``) and the config schema's; only the schema's for an algorithm that is
    not registered here."""
    from lwh.algos import ALGOS  # lazily: the algorithms import this module
    from lwh.schema import ConfigSchema

    out = dict(neutral_fields(ConfigSchema))
    if algo in ALGOS:
        out.update(neutral_fields(ALGOS[algo].defaults, "algo."))
    return out


# -- the config diff ------------------------------------------------------------------------------


class Difference(NamedTuple):
    """A key in which a config differs from an earlier record of it."""

    key: str
    before: Any  # the record's value: its neutral value, or None, where the record lacks the key
    now: Any  # the config's value (None where the config lacks the key)


def config_diff(
    before: Mapping[str, Any],
    now: Mapping[str, Any],
    *,
    ignore_keys: Iterable[str] = (),
    ignore_prefixes: tuple[str, ...] = (),
    as_text: bool = False,
    neutrals: Mapping[str, Any] | None = None,
) -> list[Difference]:
    """The keys (sorted) in which config ``now`` differs from ``before``, an earlier record of
    a run's config (a checkpoint's, or its logged MLflow params).

    A key the record lacks is a setting added since: the record counts as holding the key's
    neutral value, or None where it declares none (a setting whose null default keeps the
    old behaviour). A key ``now`` lacks counts as None there.

    Args:
        ignore_keys, ignore_prefixes: keys left out of the comparison.
        as_text: the record holds values as MLflow logs them (text): a value of ``now`` is
            compared as ``str(value)`` with the record's (a key the record lacks is compared
            by value, as above; a logged key ``now`` lacks always differs).
        neutrals: the neutral values (default: :func:`neutral_values`).
    """
    neutrals = neutral_values() if neutrals is None else neutrals
    skip = set(ignore_keys)
    out = []
    for key in sorted(set(before) | set(now)):
        if key in skip or key.startswith(ignore_prefixes):
            continue
        was = before[key] if key in before else neutrals.get(key)
        value = now.get(key)
        same = str(value) == was if as_text and key in before and key in now else was == value
        if not same:
            out.append(Difference(key, was, value))
    return out


# -- resuming -------------------------------------------------------------------------------------

#: Keys that may differ between a run and its resumption (and any ``sweep.*``: which sweep
#: launched it).
RESUMABLE_KEYS = ("train.resume_from", "train.total_steps", "tracking.flush_every_s")


def check_resumable(saved: Mapping[str, Any], now: Mapping[str, Any], sweep: bool = False) -> None:
    """Raise ConfigError if a run whose checkpoint holds config ``saved`` cannot continue
    with config ``now`` (flattened both); a sweep's resume (``sweep``) also ignores what the
    run key ignores (tracking, resume fields). A setting added since the checkpoint was
    written counts as its neutral value there (:func:`config_diff`).

    Raises:
        ConfigError: naming the first five keys that differ, with both values.
    """
    keys = (*RESUMABLE_KEYS, *KEY_EXCLUDED) if sweep else RESUMABLE_KEYS
    prefixes = ("sweep.", *KEY_EXCLUDED_PREFIXES) if sweep else ("sweep.",)
    diff = config_diff(saved, now, ignore_keys=keys, ignore_prefixes=prefixes)
    if diff:
        shown = ", ".join(f"{d.key}: {d.before!r} -> {d.now!r}" for d in diff[:5])
        raise ConfigError(f"cannot resume: the config differs from the checkpoint's ({shown})")


# -- liveness -------------------------------------------------------------------------------------

#: MLflow statuses of a run that has not ended (as far as MLflow knows).
OPEN_STATUSES = ("RUNNING", "SCHEDULED")


def is_alive(run_dir: Path | None, status: str, last_seen_s: float, now: float) -> bool:
    """Whether a process trains the run now.

    Where its run directory's lock file is on this machine, the lock tells (it is held while
    the run trains, and the kernel drops it however the process ends). Elsewhere, a run
    MLflow holds open (:data:`OPEN_STATUSES`) is alive while its last sign of life
    (``last_seen_s``, unix time: its last heartbeat, else its start) is at most
    :data:`STALE_S` old; ``kill -9`` or a lost machine leaves it RUNNING, and it then counts
    as stopped.
    """
    if run_dir is not None and (Path(run_dir) / LOCK_NAME).is_file():
        return is_locked(Path(run_dir))
    return status in OPEN_STATUSES and now - last_seen_s <= STALE_S
