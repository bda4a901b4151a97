# @package _global_
# Fig. 8: the dense reward (Appendix E): LwH with both priors at sigma_h 0.2-0.5 (the paper
# compares prior strengths: "in most cases", "if the influence of the prior policy is too
# strong") and A3C, 3 seeds each (27 runs, 1.4e7 env steps each), MLflow experiment `fig8`.
#   python run.py -m +experiment=fig8
#   python -m experiments status fig8
# Cost here (AMD EPYC, 2 cores): about 2.2 h, estimated: 3.78e8 env steps at the ~50,000
#   env-steps/s of LwH populations here (docs/benchmarks.md; A3C's 3 runs took 19 min as 2
#   populations in Table I).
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
