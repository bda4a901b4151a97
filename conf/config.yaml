# lwh: one training run. Every key and its default: lwh/schema.py, ConfigSchema (the paper's
# Table II, SPEC section 4); each algo/ option's: its algorithm's config dataclass.
defaults:
  - base_config
  - prior: senavo   # before algo: algo=a3c overrides it with prior=none
  - algo: lwh
  - reward: sparse
  - env: paper
  - engine: numpy   # torch: engine.device=cpu|cuda|cuda:N; auto: torch on a GPU where present
  - tracking: mlflow
  - pbt: none       # truncation: population-based training (lwh/train/pbt.py)
  # -m: runs alike but for seed / sigma_h / beta train as populations (hydra/launcher=basic: one by one)
  - override hydra/launcher: population
  # -m: presets' grids (hydra.sweeper.grids), narrowed by the command line; see lwh/sweep.py
  - override hydra/sweeper: grid
  - _self_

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
