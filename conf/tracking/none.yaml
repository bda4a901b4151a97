# No tracking: the no-op tracker (lwh/tracking/base.py); no MLflow store is opened.
backend: none
