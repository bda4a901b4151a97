"""The tiny training budgets the tests run at, as Hydra overrides, written in one place.

``TINY`` is the budget most end-to-end tests train at (1280 steps, one evaluation of 2
episodes of at most 40 steps); ``tiny(**changes)`` is that budget with some values changed
or left out; ``budget(**values)`` names only the given values. Each value goes by a short
name (``steps``, ``eval_every``, ...) that ``KEYS`` maps to its config key.
"""

from __future__ import annotations

#: Short name -> the override key it sets.
KEYS = {
    "steps": "train.total_steps",
    "log_every": "train.log_every",
    "checkpoint_every": "train.checkpoint_every",
    "num_envs": "train.num_envs",
    "eval_every": "eval.every",
    "episodes": "eval.episodes",
    "trajectories": "eval.trajectories",
    "max_steps": "+env.overrides.max_steps",
}

#: The values of ``TINY``, by short name.
TINY_VALUES: dict[str, int] = {
    "steps": 1280,
    "log_every": 640,
    "eval_every": 1280,
    "episodes": 2,
    "trajectories": 1,
    "max_steps": 40,
}


def budget(**values: int | None) -> list[str]:
    """The overrides that set exactly ``values`` (short names, see ``KEYS``), in ``KEYS``
    order; a value of None is left out. An unknown name is a ``ValueError`` naming it."""
    unknown = sorted(set(values) - set(KEYS))
    if unknown:
        raise ValueError(f"unknown budget name(s) {unknown}; choose from {sorted(KEYS)}")
    return [f"{key}={values[name]}" for name, key in KEYS.items() if values.get(name) is not None]


def tiny(**changes: int | None) -> list[str]:
    """``TINY`` with ``changes``: ``tiny(steps=3200)`` trains longer, ``tiny(max_steps=None)``
    keeps the simulator's own episode length, ``tiny(num_envs=4)`` adds a value."""
    return budget(**{**TINY_VALUES, **changes})


#: The tiny budget itself.
TINY: list[str] = tiny()
