# @package _global_
# Tuning DDPGfD (Vecerik et al. 2017), whose settings the paper does not publish: an Optuna
# study (hydra/sweeper=optuna, TPE) over the actor's and the critic's learning rates, the
# n of the n-step return, the weights of the n-step loss and of the action-gradient term of
# the priority, and the prioritisation exponents. The budget is LwH's three seeds at 1.4e7
# env steps (4.2e7 env steps): 12 trials of 3.5e6 steps; the objective is the mean of the
# last 3 evaluations of eval/success_rate. MLflow experiment `tune_ddpgfd` (the study is its
# parent run); the study in optuna.db beside the MLflow store.
#   python run.py -m +experiment=tune_ddpgfd                    # the study (again: it goes on)
#   python run.py -m +experiment=tune_ddpgfd prior=naive        # another study, Naive-Pri's
#   python -m experiments status tune_ddpgfd                    # where it stands
defaults:
  - override /algo: ddpgfd
train:
  total_steps: 3500000
algo:
  # per_beta anneals to 1 over the trial's budget, as over T_max in a full run.
  per_beta_steps: ${train.total_steps}
eval:
  every: 250000
hydra:
  sweeper:
    # The study's sweeper (hydra/sweeper=optuna's): Hydra applies no `override /hydra/sweeper`
    # from a config appended on the command line, so the preset names the class.
    _target_: hydra_plugins.lwh_optuna_sweeper.optuna_sweeper.OptunaSweeper
    preset: tune_ddpgfd
    n_trials: 12
    batch_size: 4
    metric: eval/success_rate
    last_k: 3
    sampler: {name: tpe, seed: 0, n_startup_trials: 4}
    pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 1000000}
    # Ranges around DDPG's (Lillicrap et al. 2016: 1e-4, 1e-3) and DDPGfD's (Vecerik et al.
    # 2017: n = 10, lambda's 1, PER's alpha 0.4-0.6, beta 0.4-0.6) published settings.
    params:
      algo:
        actor_lr: {type: float, low: 1.0e-5, high: 1.0e-3, log: true}
        critic_lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
        n_step: {type: categorical, choices: [1, 5, 10]}
        lambda_n: {type: float, low: 0.1, high: 1.0}
        lambda_a: {type: float, low: 0.1, high: 1.0}
        per_alpha: {type: float, low: 0.2, high: 0.8}
        per_beta: {type: float, low: 0.4, high: 1.0}
tracking:
  experiment: tune_ddpgfd
