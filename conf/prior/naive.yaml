# Naive-Pri; its released-code switches (first_leg, reset_each_episode, map_size_m):
# lwh/schema.py, PriorSchema.
name: naive
