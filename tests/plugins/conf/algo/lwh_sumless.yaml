# A broken LwH variant (tests/plugins/lwh_broken.py), refused before anything is written.
defaults:
  - lwh_sumless_schema
  - _self_
