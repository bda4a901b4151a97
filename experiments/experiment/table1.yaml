# @package _global_
# Table I / Fig. 4 (sparse reward, 1.4e7 env steps, 3 seeds): LwH, POfD and DDPGfD with each
# prior, and A3C (no prior) once per seed; 21 runs in one MLflow experiment, `table1`.
#   python run.py -m +experiment=table1                      # the whole table
#   python run.py -m +experiment=table1 algo=lwh seed=0      # a part of it
#   python -m experiments status table1                      # where it stands
# Cost here (AMD EPYC, 2 cores): about 5 h, from its parts as measured here: LwH's 6 runs
#   37 min (2 populations of 3, one per core), A3C's 3 runs 19 min, POfD's 6 runs 1.9 h (beside other
#   runs; POfD steps at 98% of LwH's rate), DDPGfD's 6 runs about 3.2 h (2 populations of 3,
#   ~3,600 env-steps/s each on a core of its own): 2.94e8 env steps in all.
hydra:
  sweeper:
    grids:
      table1:
        - {algo: "lwh,pofd,ddpgfd", prior: "senavo,naive", seed: "0,1,2"}
        - {algo: a3c, seed: "0,1,2"}
tracking:
  experiment: table1
