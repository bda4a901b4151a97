preset: paper
# Any lwh.envs.NavParams field, e.g. overrides: {scope_m: 150.0}
overrides: {}
