# @package _global_
# Fig. 6: LwH's robustness to sigma_h and beta: 2 priors x 4 sigma_h x 4 beta x 3 seeds
# (96 runs, 1.4e7 env steps each), MLflow experiment `fig6`.
#   python run.py -m +experiment=fig6
#   python -m experiments status fig6
# Size: 1.34e9 env steps, trained as 6 populations of 16 (docs/benchmarks.md has the rate of
# populations); `python -m experiments status fig6` gives the ETA while it trains.
hydra:
  sweeper:
    grids:
      fig6:
        - prior: senavo,naive
          sigma_h: 0.2,0.3,0.4,0.5
          beta: 5e-6,1e-5,5e-5,1e-4
          seed: 0,1,2
tracking:
  experiment: fig6
