# @package _global_
# Fig. 6: LwH robustness to sigma_h and beta; 2 priors x 4 x 4, 3 seeds (96 runs).
#   python run.py -m +experiment=fig6
hydra:
  sweeper:
    params:
      prior: senavo,naive
      sigma_h: 0.2,0.3,0.4,0.5
      beta: 5e-6,1e-5,5e-5,1e-4
      seed: 0,1,2
tracking:
  experiment: fig6
