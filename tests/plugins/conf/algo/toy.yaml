# The toy algorithm of tests/plugins/toy_algo.py: its keys and defaults are ToyConfig's.
defaults:
  - toy_schema
  - override /prior@_global_.prior: none
  - _self_
