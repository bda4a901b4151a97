# @package _global_
# Population-based training of LwH's sigma_h and beta (pbt=truncation, lwh/train/pbt.py)
# against the paper's fixed schedule: Naive-Pri, 8 members (sigma_h 0.2-0.5 x 2 seeds) in one
# population; every 1e6 env steps the bottom quarter by eval/success_rate copies a member of
# the top quarter and perturbs its sigma_h and beta by 0.8 or 1.25. 1.4e7 env steps per
# member (1.12e8 in all), MLflow experiment `pbt_lwh`. The fixed schedule at equal env steps:
# the same grid with pbt=none (`python run.py -m +experiment=pbt_lwh pbt=none`, keyed apart).
#   python run.py -m +experiment=pbt_lwh
#   python -m experiments status pbt_lwh
defaults:
  - override /pbt: truncation
hydra:
  sweeper:
    grids:
      pbt_lwh:
        - {algo: lwh, prior: naive, sigma_h: "0.2,0.3,0.4,0.5", seed: "0,1"}
tracking:
  experiment: pbt_lwh
