# Any lwh.envs.NavParams field over the preset's: +env.overrides.scope_m=150
preset: paper_text
