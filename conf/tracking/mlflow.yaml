# MLflow, the schema's default: every key in lwh/schema.py, TrackingSchema.
