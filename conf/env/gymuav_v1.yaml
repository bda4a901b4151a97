preset: gymuav_v1
# Any lwh.envs.NavParams field, e.g. +env.overrides.scope_m=150
overrides: {}
