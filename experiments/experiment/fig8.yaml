# @package _global_
# Fig. 8: the dense reward (Appendix E): LwH with both priors at sigma_h 0.2-0.5 (the paper
# compares prior strengths: "in most cases", "if the influence of the prior policy is too
# strong") and A3C, 3 seeds each (27 runs, 1.4e7 env steps each), MLflow experiment `fig8`.
#   python run.py -m +experiment=fig8
#   python -m experiments status fig8
# Size: 3.78e8 env steps; `python -m experiments status fig8` gives the ETA while it trains.
defaults:
  - override /reward: dense
hydra:
  sweeper:
    grids:
      fig8:
        - {algo: lwh, prior: "senavo,naive", sigma_h: "0.2,0.3,0.4,0.5", seed: "0,1,2"}
        - {algo: a3c, seed: "0,1,2"}
tracking:
  experiment: fig8
