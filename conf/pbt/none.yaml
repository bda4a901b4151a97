# No population-based training, the schema's default (lwh/schema.py, PbtSchema: interval 0).
