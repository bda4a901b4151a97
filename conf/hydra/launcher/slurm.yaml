# hydra/launcher=slurm: one run per SLURM job, as a job array (Hydra's submitit_slurm launcher;
# its keys, lwh's defaults: LwhSubmititSlurmConf in hydra_plugins/lwh_population_launcher/
# hydra_launchers.py; every key in docs/training.md, "Launchers"). Set your cluster here or on
# the command line (hydra.launcher.partition=cpu), e.g.:
#   partition: cpu
#   additional_parameters: {account: myproject}
#   setup: ["module load python/3.11", "export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1"]
defaults:
  - lwh_submitit_slurm
  - _self_
