# @package _global_
# Tuning POfD (Kang et al. 2018), whose settings the paper does not publish: an Optuna study
# (hydra/sweeper=optuna, TPE) over lambda_1, the weight of the occupancy-measure reward bonus,
# and the discriminator's learning rate, on the prior's demonstrations. The budget is LwH's
# three seeds at 1.4e7 env steps (4.2e7 env steps): 12 trials of 3.5e6 steps; the objective
# is the mean of the last 3 evaluations of eval/success_rate. MLflow experiment `tune_pofd`
# (the study is its parent run); the study in optuna.db beside the MLflow store.
#   python run.py -m +experiment=tune_pofd                      # the study (again: it goes on)
#   python run.py -m +experiment=tune_pofd prior=naive          # another study, Naive-Pri's
#   python -m experiments status tune_pofd                      # where it stands
defaults:
  - override /algo: pofd
train:
  total_steps: 3500000
eval:
  every: 250000
hydra:
  sweeper:
    # The study's sweeper (hydra/sweeper=optuna's): Hydra applies no `override /hydra/sweeper`
    # from a config appended on the command line, so the preset names the class.
    _target_: hydra_plugins.lwh_optuna_sweeper.optuna_sweeper.OptunaSweeper
    preset: tune_pofd
    n_trials: 12
    batch_size: 4
    metric: eval/success_rate
    last_k: 3
    sampler: {name: tpe, seed: 0, n_startup_trials: 4}
    pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 1000000}
    # Nested by config key, so that the command line reaches each bound
    # (hydra.sweeper.params.algo.lambda_1.high=0.1).
    params:
      algo:
        # lambda_1 in [1e-4, 1] around POfD's own 1e-3..1e-1 (Kang et al. 2018).
        lambda_1: {type: float, low: 1.0e-4, high: 1.0, log: true}
        disc_lr: {type: float, low: 1.0e-5, high: 1.0e-3, log: true}
tracking:
  experiment: tune_pofd
