# POfD (Kang et al. 2018; SPEC section 5): a discriminator between the policy's and the
# prior's demonstrations reshapes the reward, r' = r - lambda_1 log D, on the A3C learner
# (LwH's, without the prior in the behaviour). The demonstrations are generated on first use
# and cached, as DDPGfD's. Every key and its default: lwh/algos/pofd.py, POfDConfig (the
# learner's keys from LwHConfig).
defaults:
  - pofd_schema
  - _self_
