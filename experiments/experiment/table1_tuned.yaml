# @package _global_
# Table I's baselines with tuned settings: POfD and DDPGfD with each prior and 3 seeds at
# Table I's 1.4e7 env steps, each algorithm with the best settings of its study
# (+experiment=tune_pofd, tune_ddpgfd), given as overrides. `python -m analysis tuning`
# writes those overrides. MLflow experiment `table1_tuned`, beside `table1`'s untuned runs.
#   python run.py -m +experiment=table1_tuned algo=pofd algo.lambda_1=0.0056 algo.disc_lr=6.1e-4
#   python run.py -m +experiment=table1_tuned algo=ddpgfd algo.actor_lr=... algo.n_step=...
#   python -m analysis table1 --experiment table1_tuned        # the tuned table
#   python -m experiments status table1_tuned                  # where it stands
hydra:
  sweeper:
    grids:
      table1_tuned:
        - {algo: "pofd,ddpgfd", prior: "senavo,naive", seed: "0,1,2"}
tracking:
  experiment: table1_tuned
