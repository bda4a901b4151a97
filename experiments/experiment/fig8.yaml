# @package _global_
# Fig. 8: dense reward (Appendix E), LwH with both priors, 3 seeds; A3C with
#   python run.py -m +experiment=fig8 algo=a3c 'hydra.sweeper.params.prior=none'
defaults:
  - override /reward: dense
hydra:
  sweeper:
    params:
      prior: senavo,naive
      seed: 0,1,2
tracking:
  experiment: fig8
