# SE-NAVO, the schema's default prior: every key as in lwh/schema.py, PriorSchema.
