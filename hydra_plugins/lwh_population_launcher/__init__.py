"""lwh's Hydra launcher: ``hydra/launcher=population`` (the default of ``run.py -m``)."""
