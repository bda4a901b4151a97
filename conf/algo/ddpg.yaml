# DDPG (Lillicrap et al. 2016): DDPGfD with no demonstrations; defaults in lwh/algos/ddpgfd.py.
defaults:
  - ddpg_schema
  - override /prior@_global_.prior: none
  - _self_
