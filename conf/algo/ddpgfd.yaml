# DDPGfD (Vecerik et al. 2017; SPEC section 5): DDPG with the prior's demonstrations in a
# prioritized replay memory, 1-step + n-step critic loss, L2. The demonstrations (1e6
# transitions of the chosen prior at sigma_h) are generated on first use and cached
# ($LWH_DEMO_CACHE, else ~/.cache/lwh/demos). Every key and its default (with its source)
# live in one place: lwh/algos/ddpgfd.py, DDPGfDConfig.
defaults:
  - ddpgfd_schema
  - _self_
