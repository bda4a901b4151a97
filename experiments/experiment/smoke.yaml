# @package _global_
# Every algorithm end to end at a tiny budget (4,000 env steps, small demonstration sets, one
# seed), MLflow experiment `smoke`: a quick check of an install or a change.
#   python run.py -m +experiment=smoke
# Size: 6 runs of 4,000 env steps (a few minutes, most of it start-up and demonstrations).
train:
  total_steps: 4000
  num_envs: 4
  log_every: 1000
  checkpoint_every: 2000
eval:
  every: 2000
  episodes: 5
  trajectories: 2
hydra:
  sweeper:
    grids:
      smoke:
        - {algo: lwh, prior: "senavo,naive", seed: 0}
        - {algo: a3c, seed: 0}
        - {algo: pofd, prior: senavo, algo.demo_transitions: 4000, seed: 0}
        - {algo: ddpgfd, prior: senavo, algo.demo_transitions: 4000, algo.learning_starts: 500, seed: 0}
        - {algo: ddpg, algo.learning_starts: 500, seed: 0}
tracking:
  experiment: smoke
