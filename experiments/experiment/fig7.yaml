# @package _global_
# Fig. 7: LwH without prior decay (beta = 0): 2 priors x 4 sigma_h x 3 seeds (24 runs,
# 1.4e7 env steps each), MLflow experiment `fig7`.
#   python run.py -m +experiment=fig7
#   python -m experiments status fig7
# Cost here (2-core AMD EPYC, measured): COST_FIG7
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
