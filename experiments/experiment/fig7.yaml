# @package _global_
# Fig. 7: LwH without prior decay (beta = 0), sigma_h in {0.2..0.5}, both priors, 3 seeds.
#   python run.py -m +experiment=fig7
beta: 0.0
hydra:
  sweeper:
    params:
      prior: senavo,naive
      sigma_h: 0.2,0.3,0.4,0.5
      seed: 0,1,2
tracking:
  experiment: fig7
