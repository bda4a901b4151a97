"""``hydra/sweeper=optuna``: an Optuna study behind Hydra's multirun, its trials trained in
batches (one population each where they can share one) on any launcher."""
