"""A study's search space, from the config (``hydra.sweeper.params``), checked before any
trial starts.

Each entry names a config key and an Optuna distribution::

    algo.lambda_1: {type: float, low: 1.0e-4, high: 1.0, log: true}
    algo.n_step: {type: int, low: 1, high: 10}
    algo.noise: {type: categorical, choices: [gaussian, ou]}

``float`` takes ``low``, ``high`` and optionally ``log`` or ``step``; ``int`` the same (``step``
defaults to 1); ``categorical`` takes ``choices`` (numbers, strings, booleans). A key the
config lacks, an empty range, a kind of distribution Optuna lacks, an option a kind does not
take, or a kind that does not fit the key's current value (a float for an integer setting)
is a :class:`SpaceError` naming the key.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf

#: The kinds of distribution, and the options each takes (besides ``type``).
KINDS: dict[str, tuple[str, ...]] = {
    "float": ("low", "high", "log", "step"),
    "int": ("low", "high", "log", "step"),
    "categorical": ("choices",),
}
_MISSING = object()


class SpaceError(ValueError):
    """A search space that cannot be searched; the message names the key."""


def _number(key: str, spec: Mapping[str, Any], name: str, kind: str) -> float:
    value = spec.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpaceError(f"hydra.sweeper.params.{key}: {kind} needs a number {name}, not {value!r}")
    if kind == "int" and not float(value).is_integer():
        raise SpaceError(f"hydra.sweeper.params.{key}: int needs a whole {name}, not {value!r}")
    if not math.isfinite(value):
        raise SpaceError(f"hydra.sweeper.params.{key}: {name}={value!r} is not finite")
    return value


def distribution(key: str, spec: Any) -> Any:
    """The Optuna distribution that ``spec`` (one entry of ``hydra.sweeper.params``) names."""
    import optuna.distributions as od

    if not isinstance(spec, Mapping) or "type" not in spec:
        raise SpaceError(
            f"hydra.sweeper.params.{key}: give a mapping with a type ({', '.join(KINDS)}), not {spec!r}"
        )
    kind = spec["type"]
    if kind not in KINDS:
        raise SpaceError(
            f"hydra.sweeper.params.{key}: type {kind!r} is not a distribution this sweeper knows; "
            f"choose from {', '.join(KINDS)}"
        )
    unknown = sorted(set(spec) - {"type", *KINDS[kind]})
    if unknown:
        raise SpaceError(
            f"hydra.sweeper.params.{key}: {kind} takes {', '.join(KINDS[kind])}, not {', '.join(unknown)}"
        )
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, list | tuple) or not choices:
            raise SpaceError(f"hydra.sweeper.params.{key}: categorical needs a non-empty list of choices")
        bad = [c for c in choices if not (c is None or isinstance(c, bool | int | float | str))]
        if bad:
            raise SpaceError(
                f"hydra.sweeper.params.{key}: choices must be numbers, strings or booleans: {bad}"
            )
        return od.CategoricalDistribution(list(choices))
    low, high = _number(key, spec, "low", kind), _number(key, spec, "high", kind)
    if not low < high:
        raise SpaceError(
            f"hydra.sweeper.params.{key}: the range [{low}, {high}] is empty (low must be < high)"
        )
    log, step = bool(spec.get("log", False)), spec.get("step")
    if log and low <= 0:
        raise SpaceError(f"hydra.sweeper.params.{key}: log needs low > 0, not {low}")
    if log and step is not None:
        raise SpaceError(f"hydra.sweeper.params.{key}: log and step do not go together")
    if step is not None:
        step = _number(key, spec, "step", kind)
        if step <= 0:
            raise SpaceError(f"hydra.sweeper.params.{key}: step must be > 0, not {step}")
    if kind == "int":
        return od.IntDistribution(int(low), int(high), log=log, step=int(step or 1))
    return od.FloatDistribution(float(low), float(high), log=log, step=None if step is None else float(step))


def _fits(kind: str, current: Any, spec: Mapping[str, Any]) -> bool:
    """Whether values of ``kind`` may replace the config's ``current`` value."""
    if current is None:
        return True
    if isinstance(current, bool):
        return kind == "categorical" and all(isinstance(c, bool) for c in spec["choices"])
    if isinstance(current, int):
        return kind == "int" or (
            kind == "categorical"
            and all(isinstance(c, int) and not isinstance(c, bool) for c in spec["choices"])
        )
    if isinstance(current, float):
        return kind in ("float", "int") or (
            kind == "categorical"
            and all(isinstance(c, int | float) and not isinstance(c, bool) for c in spec["choices"])
        )
    if isinstance(current, str):
        return kind == "categorical" and all(isinstance(c, str) for c in spec["choices"])
    return False


def _leaves(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{dotted key: spec}``: nested mappings (``algo: {lambda_1: {type: ...}}``, which the
    command line can reach: ``hydra.sweeper.params.algo.lambda_1.high=0.5``) and dotted keys
    (``algo.lambda_1: {type: ...}``) alike; a spec is a mapping with a ``type`` (or not a
    mapping: refused by :func:`distribution`)."""
    out: dict[str, Any] = {}
    for key, spec in params.items():
        dotted = f"{prefix}{key}"
        if isinstance(spec, Mapping) and "type" not in spec and spec:
            out.update(_leaves(spec, f"{dotted}."))
        else:
            out[dotted] = spec
    return out


def search_space(params: Mapping[str, Any] | None, config: DictConfig) -> dict[str, Any]:
    """``{key: distribution}`` of ``hydra.sweeper.params``, each key checked against the
    task's composed ``config``: it must exist (a setting of the chosen algorithm, say), not be
    Hydra's or the sweep's own, and take the distribution's values."""
    if OmegaConf.is_config(params):
        params = OmegaConf.to_container(params, resolve=True)  # type: ignore[assignment]
    leaves = _leaves(params or {})
    if not leaves:
        raise SpaceError("hydra.sweeper.params is empty: give the study something to search")
    space = {}
    for key, spec in leaves.items():
        if key.startswith(("hydra.", "sweep.", "+", "~")) or key in ("hydra", "sweep"):
            raise SpaceError(f"hydra.sweeper.params.{key}: only the run's own settings can be searched")
        plain = OmegaConf.to_container(spec, resolve=True) if OmegaConf.is_config(spec) else spec
        dist = distribution(key, plain)
        current = OmegaConf.select(config, key, default=_MISSING)
        if current is _MISSING:
            raise SpaceError(f"hydra.sweeper.params.{key}: the config has no key {key}")
        if OmegaConf.is_config(current):
            raise SpaceError(f"hydra.sweeper.params.{key}: {key} is a group of settings, not a setting")
        if not _fits(plain["type"], current, plain):
            raise SpaceError(
                f"hydra.sweeper.params.{key}: a {plain['type']} distribution does not fit {key}, "
                f"which holds {current!r} ({type(current).__name__})"
            )
        space[key] = dist
    return space


def as_override(key: str, value: Any) -> str:
    """``key=value`` in Hydra's grammar, so that the trial's job gets exactly ``value``."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "null"
    elif isinstance(value, int | float):
        text = repr(value)
    else:
        # The grammar reads a backslash as an escape only before a quote (or the closing one).
        escaped = re.sub(r"(\\+)(?='|$)", lambda m: m.group(1) * 2, str(value))
        text = "'" + escaped.replace("'", "\\'") + "'"
    return f"{key}={text}"


def describe(space: Mapping[str, Any]) -> dict[str, str]:
    """The space as MLflow params of the study's run (``space.<key>``: the distribution)."""
    import optuna.distributions as od

    return {
        f"space.{k}": json.dumps(json.loads(od.distribution_to_json(d))) for k, d in sorted(space.items())
    }
