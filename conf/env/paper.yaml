# The paper's simulator, the schema's default (lwh/schema.py, EnvSchema). Any
# lwh.envs.NavParams field over the preset's: +env.overrides.scope_m=150
