backend: mlflow
# null: $MLFLOW_TRACKING_URI if set, else sqlite:///<launch dir>/mlflow.db
tracking_uri: null
experiment: lwh
flush_every_s: 30.0
