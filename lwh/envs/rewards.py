"""Reward schemes (SPEC section 2), batched over envs.

Each scheme is a pure function of one step's outcome. ``sparse`` is eq. 8, the paper's
experiments; ``dense`` is Appendix E (eq. 36-38, Fig. 8); ``gymuav_sparse`` is the released
gym-uav code's "sparse" coefficients.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from lwh.engine import namespace


class StepOutcome(NamedTuple):
    """What a reward may depend on, for one step of N envs."""

    success: Any  # (N,) bool
    crash: Any  # (N,) bool
    progress_m: Any  # (N,) metres moved toward the goal this step
    readings_m: Any  # (N, R) range readings after the move, metres (in [0, scope_m])
    action: Any  # (N, 2) clipped action


def sparse_reward(out: StepOutcome) -> Any:
    """Eq. 8: 1 on the success step, 0 otherwise; a crash only ends the episode."""
    xp = namespace(out.success)
    return xp.astype(out.success, xp.float64)


#: Appendix E weights (beta_d, beta_o, beta_s, beta_c).
DENSE_WEIGHTS = (1.0, 10.0, 5.0, 1.0)
#: Safety distance d_s of eq. 37, normalised by the 100 m scope of every preset.
DENSE_SAFE_DISTANCE_M = 10.0


def dense_reward(out: StepOutcome, scope_m: float = 100.0, as_printed: bool = False) -> Any:
    """Appendix E: ``b_d*r_d + b_o*r_o + b_s*r_sp + b_c*r_c``.

    ``r_d`` is the progress toward the goal in metres (eq. 36); ``r_o = min(min_i d_i - d_s, 0)``
    over the 16 readings normalised by ``scope_m``; ``r_sp`` is eq. 8; ``r_c = -1`` a step. The paper prints
    ``max(min_i d_i - d_s, 0)``, which rewards distance although the text calls it a penalty;
    ``as_printed=True`` (scheme ``dense_printed``) uses that form.
    """
    b_d, b_o, b_s, b_c = DENSE_WEIGHTS
    d_s = DENSE_SAFE_DISTANCE_M / scope_m
    xp = namespace(out.readings_m)
    # min_i (d_i / scope) = (min_i d_i) / scope exactly: division by a positive number keeps order.
    gap = xp.min(out.readings_m, axis=1) / scope_m - d_s
    r_o = xp.clip(gap, min=0.0) if as_printed else xp.clip(gap, max=0.0)
    return b_d * out.progress_m + b_o * r_o + b_s * sparse_reward(out) - b_c


def gymuav_sparse_reward(out: StepOutcome) -> Any:
    """Released gym-uav "sparse": +50 success, -50 crash, -0.03 a step, -0.001*|a|."""
    xp = namespace(out.action)
    norm = xp.hypot(out.action[:, 0], out.action[:, 1])
    success, crash = xp.astype(out.success, xp.float64), xp.astype(out.crash, xp.float64)
    return 50.0 * success - 50.0 * crash - 0.03 - 0.001 * norm


REWARD_SCHEMES: dict[str, Callable[..., Any]] = {
    "sparse": sparse_reward,
    "dense": dense_reward,
    "dense_printed": dense_reward,
    "gymuav_sparse": gymuav_sparse_reward,
}


def get_reward_fn(name: str, scope_m: float) -> Callable[[StepOutcome], Any]:
    """The reward function called ``name``.

    Raises:
        ValueError: for an unknown scheme, listing the valid ones.
    """
    if name not in REWARD_SCHEMES:
        raise ValueError(f"unknown reward scheme {name!r}; valid schemes: {sorted(REWARD_SCHEMES)}")
    if name in ("dense", "dense_printed"):
        as_printed = name == "dense_printed"
        return lambda out: dense_reward(out, scope_m, as_printed)
    return REWARD_SCHEMES[name]
