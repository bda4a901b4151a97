# A3C: the LwH learner with no prior (pi_b = pi_theta); defaults in lwh/algos/lwh_config.py.
defaults:
  - a3c_schema
  - override /prior@_global_.prior: none
  - _self_
