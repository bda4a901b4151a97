"""Non-expert helpers (SPEC section 3): ``senavo`` (SenAvo-Pri) and ``naive`` (Naive-Pri)."""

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
    "PRIORS",
    "NaiveLegs",
    "NaivePrior",
    "RulePrior",
    "SenAvoPrior",
    "make_prior",
    "prior_std",
    "steer_to_target",
]
