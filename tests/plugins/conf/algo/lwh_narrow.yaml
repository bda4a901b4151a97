# A broken LwH variant (tests/plugins/lwh_broken.py), refused before anything is written.
defaults:
  - lwh_narrow_schema
  - _self_
