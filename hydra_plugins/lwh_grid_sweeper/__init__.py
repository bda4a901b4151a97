"""``hydra/sweeper=grid``: presets' grids (unions of sub-grids) narrowed by the command line."""
