# LwH with a KL penalty to the prior (tests/plugins/lwh_kl.py): its keys are KLConfig's.
defaults:
  - lwh_kl_schema
  - _self_
