"""The paper's presets (``experiments/experiment/*.yaml``, used as ``+experiment=<name>``)
and ``python -m experiments status <preset>``."""
