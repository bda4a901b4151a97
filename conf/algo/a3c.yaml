# A3C: the same learner with no prior (pi_b = pi_theta).
defaults:
  - lwh
  - override /prior@_global_.prior: none
  - _self_

name: a3c
use_prior: false
