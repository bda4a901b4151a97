# DDPG (Lillicrap et al. 2016): DDPGfD with no demonstrations, 1-step loss, no L2, uniform
# replay; defaults in lwh/algos/ddpgfd.py (plain_ddpg).
defaults:
  - ddpg_schema
  - override /prior@_global_.prior: none
  - _self_
