# LwH (Sec. III-B, Algorithm 1): behaviour policy = learned x prior Gaussian.
# Every key and its default live in one place: lwh/algos/lwh_config.py, LwHConfig (Table II).
# Override any of them: algo.update=a3c, algo.minibatches=4, algo.runner=async, ...
defaults:
  - lwh_schema
  - _self_
