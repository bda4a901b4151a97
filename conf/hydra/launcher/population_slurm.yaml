# hydra/launcher=population_slurm: populations as SLURM jobs, one per submitit.cpus_per_task
# populations (the population launcher with backend=submitit; defaults: SubmititConf in
# hydra_plugins/lwh_population_launcher/submitit_backend.py; every key in docs/training.md,
# "Launchers"). Try it on this machine with hydra.launcher.submitit.cluster=local. Set your
# cluster here or on the command line (hydra.launcher.submitit.partition=cpu), e.g.:
#   submitit:
#     partition: cpu
#     additional_parameters: {account: myproject}
defaults:
  - population
  - _self_

backend: submitit
