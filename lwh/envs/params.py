"""Simulator parameters: the frozen per-preset numbers of SPEC section 1.

A preset is a :class:`NavParams`; every field can be overridden by keyword through
:func:`make_params`. Parameters are split from state (gymnax style): the batched core takes
them as a read-only argument.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

#: Range-finder angles relative to the heading, clockwise positive (SPEC section 1).
BASIC_RAY_ANGLES = tuple(k * math.pi / 16 for k in (-8, -6, -4, -2, 0, 2, 4, 6, 8))
EXTRA_RAY_ANGLES = tuple(k * math.pi / 16 for k in (-12, -3, -1, 1, 3, 12, 16))


@dataclass(frozen=True)
class NavParams:
    """Every number that defines one navigation task family.

    Heights of the buildings are ``height_base_m + height_step_m * i`` with ``i`` uniform
    on ``{height_level_min, ..., height_level_max}``. A building is an obstacle iff its
    height exceeds ``altitude_m``.
    """

    period_m: float = 180.0
    num_cells: int = 15
    radius_m: float = 60.0
    height_base_m: float = 30.0
    height_step_m: float = 23.0
    height_level_min: int = 1
    height_level_max: int = 9
    altitude_m: float = 100.0
    pad_cells: int = 64
    goal_radius_m: float = 10.0
    min_start_goal_m: float = 200.0
    max_speed_mps: float = 50.0
    scope_m: float = 100.0
    clearance_m: float = 1.0
    max_steps: int = 2000
    lost_distance_m: float = 10_000.0
    basic_ray_angles: tuple[float, ...] = field(default=BASIC_RAY_ANGLES)
    extra_ray_angles: tuple[float, ...] = field(default=EXTRA_RAY_ANGLES)

    def __post_init__(self) -> None:
        positive = ("period_m", "radius_m", "max_speed_mps", "scope_m", "goal_radius_m")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("num_cells", "max_steps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not (isinstance(self.pad_cells, (int, np.integer)) and self.pad_cells >= 0):
            raise ValueError(f"pad_cells must be an integer >= 0, got {self.pad_cells!r}")
        if self.clearance_m < 0 or self.min_start_goal_m < 0:
            raise ValueError("clearance_m and min_start_goal_m must be >= 0")
        if self.height_level_min > self.height_level_max:
            raise ValueError(
                f"height_level_min ({self.height_level_min}) exceeds "
                f"height_level_max ({self.height_level_max})"
            )
        if self.radius_m + self.clearance_m >= self.period_m / 2:
            raise ValueError(
                "radius_m + clearance_m must be below period_m / 2 so that a start "
                f"position exists in every cell (got {self.radius_m} + {self.clearance_m} "
                f"vs {self.period_m / 2})"
            )
        diagonal = math.sqrt(2.0) * self.period_m * self.num_cells
        if self.min_start_goal_m >= diagonal:
            raise ValueError(
                f"min_start_goal_m={self.min_start_goal_m} cannot be met in a task area "
                f"whose diagonal is {diagonal:.1f} m"
            )

    # Derived values, computed in one place.
    @property
    def grid_size(self) -> int:
        """Cells per side of the height grid, padding included."""
        return self.num_cells + 2 * self.pad_cells

    @property
    def ray_angles(self) -> np.ndarray:
        """All range-finder angles in observation order (basic, then extra), shape (R,)."""
        return np.asarray(self.basic_ray_angles + self.extra_ray_angles, dtype=np.float64)

    @property
    def num_basic_rays(self) -> int:
        """Number of basic range finders (observation indices 0..num_basic_rays-1)."""
        return len(self.basic_ray_angles)

    @property
    def obs_dim(self) -> int:
        """Length of the observation vector."""
        return len(self.basic_ray_angles) + 6 + len(self.extra_ray_angles)

    @property
    def distance_scale_m(self) -> float:
        """The diagonal that normalises the goal distance (observation index 9)."""
        return math.sqrt(2.0) * self.period_m * self.num_cells

    @property
    def block_half(self) -> int:
        """Half-width m of the (2m x 2m) block of cell centres that can matter.

        A point lies in the square spanned by four neighbouring cell centres; a centre k
        squares away is at least k * period from it. Rays reach ``scope + radius`` and a
        move reaches ``max_speed + radius + clearance``, so centres up to that reach are
        kept. For the three presets m = 1: the 2x2 block the released code tests.
        """
        reach = max(
            self.scope_m + self.radius_m,
            self.max_speed_mps + self.radius_m + self.clearance_m,
        )
        return math.floor(reach / self.period_m) + 1


PRESETS: dict[str, NavParams] = {
    # The authors' sparse simulator "uav-v0", which produced the paper's numbers.
    "paper": NavParams(),
    # The numbers printed in the paper's Appendix C.
    "paper_text": NavParams(period_m=200.0, num_cells=10, height_level_min=0, height_level_max=10),
    # The authors' later gym-uav "uav-v1".
    "gymuav_v1": NavParams(
        num_cells=8,
        height_level_min=1,
        height_level_max=24,
        altitude_m=120.0,
        goal_radius_m=15.0,
        min_start_goal_m=130.0,
        max_steps=100,
    ),
}


def make_params(preset: str | NavParams = "paper", **overrides: object) -> NavParams:
    """Return the parameters of ``preset`` with ``overrides`` applied.

    Raises:
        ValueError: for an unknown preset or an unknown field name.
    """
    if isinstance(preset, NavParams):
        base = preset
    else:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; valid presets: {sorted(PRESETS)}")
        base = PRESETS[preset]
    if not overrides:
        return base
    fields = {f.name for f in dataclasses.fields(NavParams)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown simulator parameter(s) {unknown}; valid: {sorted(fields)}")
    for key in ("basic_ray_angles", "extra_ray_angles"):
        if key in overrides:
            overrides[key] = tuple(float(a) for a in overrides[key])  # type: ignore[union-attr]
    return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]
