# @package _global_
# Table I / Fig. 4 (sparse reward), LwH with both priors, 3 seeds:
#   python run.py -m +experiment=table1
#   python run.py -m +experiment=table1 algo=a3c 'hydra.sweeper.params.prior=none'
hydra:
  sweeper:
    params:
      prior: senavo,naive
      seed: 0,1,2
tracking:
  experiment: table1
