"""Sweep grids: a preset's cells, narrowed or changed by the command line.

A preset carries its grid as ``hydra.sweeper.grids.<preset>``: a list of sub-grids, each a
mapping ``key -> "v1,v2,..."`` whose cartesian product is a set of cells; the sweep is the
union of its sub-grids (Table I: LwH, POfD and DDPGfD x 2 priors x 3 seeds, plus A3C x 3
seeds, with no prior). ``hydra.sweeper.params`` (Hydra's basic-sweeper form) adds axes to
every sub-grid.

A command-line override ``key=values`` on a grid **axis** narrows it: each sub-grid with that
axis keeps the cells whose value is among ``values`` and drops out when none is; if no
sub-grid has any of the values, they replace the axis's values in every sub-grid (a change:
``seed=5``); a mix of both is refused. Sub-grids without that axis are left alone
(``prior=naive`` keeps Table I's A3C seeds). An override on any other key applies to every
cell, and a comma list there adds an axis to every sub-grid.

This module is pure: the sweeper plugin builds the jobs with it, and
``python -m experiments status`` expands the same cells without composing any config. A
run's identity (its key, the settings outside it) is :mod:`lwh.identity`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import product
from typing import Any

from lwh.identity import is_excluded

#: Override keys that select a preset: sweeping over them would lose the presets' own grids.
PRESET_KEYS = ("experiment",)


class GridError(ValueError):
    """A grid that cannot be expanded (two presets' grids, a sweep over presets, a bad
    value); the message says what to do instead."""


@dataclass(frozen=True)
class Axis:
    """One key of a grid and its values: ``strings`` as written in overrides, ``values`` as
    parsed (for comparing ``0.4`` with ``0.40``)."""

    key: str
    strings: tuple[str, ...]
    values: tuple[Any, ...]

    def narrowed(self, other: Axis) -> Axis:
        """The values of this axis that are also in ``other`` (in this axis's order)."""
        keep = [(s, v) for s, v in zip(self.strings, self.values, strict=True) if _among(v, other.values)]
        return Axis(self.key, tuple(s for s, _ in keep), tuple(v for _, v in keep))


@dataclass(frozen=True)
class Cell:
    """One run of a sweep: its position on the grid's axes and the overrides that make it."""

    axes: tuple[tuple[str, str], ...]  # (key, value string) for each axis, in grid order
    fixed: tuple[str, ...]  # the command line's other overrides, in their order

    @property
    def overrides(self) -> list[str]:
        """The job's overrides: the fixed ones first, then the axes."""
        return [*self.fixed, *(f"{k}={v}" for k, v in self.axes)]

    @property
    def label(self) -> str:
        """``key=value`` for each axis, space separated (the ``lwh.cell`` tag)."""
        return " ".join(f"{k}={v}" for k, v in self.axes)


#: Parses ``key=value`` override strings into axes (Hydra's override grammar in the plugin).
Parser = Callable[[Sequence[str]], list[Axis]]


def _among(value: Any, values: Iterable[Any]) -> bool:
    for v in values:
        if isinstance(value, int | float) and isinstance(v, int | float) and not isinstance(value, bool):
            if math.isclose(float(value), float(v), rel_tol=1e-12, abs_tol=0.0):
                return True
        elif value == v:
            return True
    return False


def _bare(key: str) -> str:
    return key.lstrip("+~")


def check_no_preset_sweep(axes: Sequence[Axis]) -> None:
    """Refuse a command-line sweep over presets (``+experiment=fig6,fig7``): Hydra would
    compose neither preset's grid and run its defaults instead."""
    for axis in axes:
        if _bare(axis.key) in PRESET_KEYS and len(axis.strings) > 1:
            raise GridError(
                f"{axis.key}={','.join(axis.strings)} sweeps over presets; each preset carries its own "
                "grid and MLflow experiment: run one preset per command"
            )


def preset_grid(grids: Mapping[str, Any] | None) -> tuple[str | None, list[dict[str, str]]]:
    """The one preset grid in ``hydra.sweeper.grids`` as (preset name, sub-grids).

    Raises:
        GridError: if two presets each carry a grid (their grids would otherwise mix or one
            would be dropped silently).
    """
    if not grids:
        return None, []
    names = sorted(grids)
    if len(names) > 1:
        raise GridError(
            f"presets {', '.join(names)} each carry a grid; combining them is not supported "
            "(each also has its own MLflow experiment): run one preset per command, "
            "narrowing it with overrides (seed=0, algo=lwh, ...)"
        )
    name = names[0]
    subgrids = grids[name]
    if not isinstance(subgrids, Sequence) or isinstance(subgrids, str) or not subgrids:
        raise GridError(f"hydra.sweeper.grids.{name} must be a non-empty list of key: values mappings")
    out = []
    for sub in subgrids:
        if not isinstance(sub, Mapping) or not sub:
            raise GridError(f"hydra.sweeper.grids.{name}: a sub-grid is a key: values mapping, not {sub!r}")
        out.append({str(k): _as_override_value(v) for k, v in sub.items()})
    return name, out


def _as_override_value(value: Any) -> str:
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def expand(
    subgrids: Sequence[Mapping[str, str]],
    params: Mapping[str, str] | None,
    command_line: Sequence[str],
    parse: Parser,
) -> list[Cell]:
    """The cells of a sweep, in order, without duplicates.

    Args:
        subgrids: the preset's sub-grids (``key -> "v1,v2"``); none: one empty grid.
        params: ``hydra.sweeper.params``, axes added to every sub-grid (sub-grid keys win).
        command_line: the sweep command's overrides.
        parse: turns ``key=value`` strings into :class:`Axis` (one per string, in order).

    Raises:
        GridError: a sweep over presets, or a narrowing that leaves no cell.
    """
    base = parse([f"{k}={v}" for k, v in (params or {}).items()])
    grids: list[list[Axis]] = []
    for sub in subgrids or [{}]:
        merged = {a.key: a for a in base}
        merged.update({a.key: a for a in parse([f"{k}={v}" for k, v in sub.items()])})
        grids.append(list(merged.values()))
    cli = parse(list(command_line))
    check_no_preset_sweep(cli)
    fixed: list[str] = []
    added: list[Axis] = []
    for given in cli:
        key = _bare(given.key)
        holders = [i for i, g in enumerate(grids) if any(_bare(a.key) == key for a in g)]
        if not holders:
            if len(given.strings) > 1:
                added.append(given)
            else:
                fixed.append(f"{given.key}={given.strings[0]}")
            continue
        on_grid = [
            v
            for v in given.values
            if any(_among(v, a.values) for i in holders for a in grids[i] if _bare(a.key) == key)
        ]
        if on_grid and len(on_grid) < len(given.values):
            off = [s for s, v in zip(given.strings, given.values, strict=True) if not _among(v, on_grid)]
            raise GridError(
                f"{given.key}={','.join(given.strings)}: {','.join(off)} is on no sub-grid of the preset "
                "while the others are; give values all on its grid (to narrow it) or all off it (to change)"
            )
        narrowed = {i: [a.narrowed(given) if _bare(a.key) == key else a for a in grids[i]] for i in holders}
        if all(any(not a.strings for a in g) for g in narrowed.values()):
            # None of the values is on the grid: they replace the axis (a change, not a narrowing).
            for i in holders:
                grids[i] = [given if _bare(a.key) == key else a for a in grids[i]]
            continue
        grids = [
            narrowed.get(i, g)
            for i, g in enumerate(grids)
            if i not in narrowed or all(a.strings for a in narrowed[i])
        ]
    cells: list[Cell] = []
    seen: set[tuple[str, ...]] = set()
    for g in grids:
        axes = [*g, *added]
        for combo in product(*(a.strings for a in axes)):
            cell = Cell(tuple((a.key, s) for a, s in zip(axes, combo, strict=True)), tuple(fixed))
            ident = tuple(sorted(cell.overrides))
            if ident not in seen:
                seen.add(ident)
                cells.append(cell)
    if not cells:
        raise GridError("the overrides leave no cell of the grid")
    return cells


def variant(fixed: Iterable[str]) -> str:
    """A sweep's settings besides its grid: the fixed overrides that change what runs compute
    (presets, tracking and hydra settings left out), sorted; '' for the preset as it is."""
    keep = []
    for item in fixed:
        key = _bare(item.split("=", 1)[0])
        if key in PRESET_KEYS or key == "hydra" or key.startswith(("hydra.", "hydra/")) or is_excluded(key):
            continue
        keep.append(item)
    return " ".join(sorted(keep))
