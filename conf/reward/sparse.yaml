# The sparse reward, the schema's default: lwh/schema.py, RewardSchema.
