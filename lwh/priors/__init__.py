"""Non-expert helpers (SPEC section 3): ``senavo`` (SenAvo-Pri) and ``naive`` (Naive-Pri);
``momentum`` for MountainCarContinuous-v0 (the standard-task checks)."""

from lwh.priors.gym_priors import GYM_PRIORS, MomentumPrior, make_gym_prior
from lwh.priors.rules import (
    PRIORS,
    NaiveLegs,
    NaivePrior,
    RulePrior,
    SenAvoPrior,
    make_prior,
    prior_std,
    steer_to_target,
)

__all__ = [
    "GYM_PRIORS",
    "PRIORS",
    "MomentumPrior",
    "NaiveLegs",
    "NaivePrior",
    "RulePrior",
    "SenAvoPrior",
    "make_gym_prior",
    "make_prior",
    "prior_std",
    "steer_to_target",
]
