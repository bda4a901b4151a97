# lwh: one training run. Defaults are the paper's Table II (SPEC section 4).
defaults:
  - base_config
  - prior: senavo   # before algo: algo=a3c overrides it with prior=none
  - algo: lwh
  - reward: sparse
  - env: paper
  - tracking: mlflow
  # -m: runs alike but for seed / sigma_h / beta train as populations (hydra/launcher=basic: one by one)
  - override hydra/launcher: population
  # -m: presets' grids (hydra.sweeper.grids), narrowed by the command line; see lwh/sweep.py
  - override hydra/sweeper: grid
  - _self_

seed: 0
sigma_h: 0.4        # the prior's standard deviation (prior.sigma_is_variance reads it as a variance)
beta: 5.0e-5        # prior decay rate (eq. 25); 0 = no decay

train:
  total_steps: 14000000   # T_max, env steps over all envs
  num_envs: 16            # J
  log_every: 20000        # train/ and loss/ metrics, env steps
  checkpoint_every: 1000000
  torch_threads: 1
  resume_from: null       # a run directory (or checkpoint file) to continue

eval:
  every: 500000
  episodes: 100
  seed: 20240601          # the evaluation tasks: the same for every run
  trajectories: 8         # final-evaluation episodes kept as an artifact and plotted

hydra:
  # Paper presets: +experiment=<name> (experiments/experiment/*.yaml).
  searchpath:
    - file://${oc.env:LWH_EXPERIMENTS,experiments}
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${algo.name}-${prior.name}-s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}-${algo.name}-${prior.name}-s${seed}
  job:
    chdir: false
