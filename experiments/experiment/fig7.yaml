# @package _global_
# Fig. 7: LwH without prior decay (beta = 0): 2 priors x 4 sigma_h x 3 seeds (24 runs,
# 1.4e7 env steps each), MLflow experiment `fig7`.
#   python run.py -m +experiment=fig7
#   python -m experiments status fig7
# Size: 3.36e8 env steps; `python -m experiments status fig7` gives the ETA while it trains.
# A tiny check of the grid: `python run.py -m +experiment=fig7 seed=0 train.total_steps=2000
#   eval.every=2000 eval.episodes=3` (8 runs).
beta: 0.0
hydra:
  sweeper:
    grids:
      fig7:
        - prior: senavo,naive
          sigma_h: 0.2,0.3,0.4,0.5
          seed: 0,1,2
tracking:
  experiment: fig7
