"""lwh's Hydra launchers: ``population`` (the default of ``run.py -m``; ``backend=submitit``
for SLURM, preset ``population_slurm``) and ``lwh_joblib`` / ``lwh_submitit_local`` /
``lwh_submitit_slurm`` (Hydra's launchers, one run per job; preset ``slurm``)."""
