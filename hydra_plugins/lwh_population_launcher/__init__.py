"""lwh's Hydra launchers: ``population`` (the default of ``run.py -m``; ``backend=submitit``
for SLURM, preset ``population_slurm``) and ``lwh_joblib`` / ``lwh_submitit_local`` /
``lwh_submitit_slurm`` (Hydra's launchers, one run per job; preset ``slurm``).

These modules do without ``from __future__ import annotations``: Hydra's plugin scan runs them
outside ``sys.modules``, where ``dataclasses`` cannot read string annotations."""
