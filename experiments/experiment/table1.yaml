# @package _global_
# Table I / Fig. 4 (sparse reward, 1.4e7 env steps, 3 seeds): LwH, POfD and DDPGfD with each
# prior, and A3C (no prior) once per seed; 21 runs in one MLflow experiment, `table1`.
#   python run.py -m +experiment=table1                      # the whole table
#   python run.py -m +experiment=table1 algo=lwh seed=0      # a part of it
#   python -m experiments status table1                      # where it stands
# Size: 2.94e8 env steps; DDPGfD's runs step several times slower than the others (docs/benchmarks.md).
# `python -m experiments status table1` gives the ETA from the runs' own progress.
hydra:
  sweeper:
    grids:
      table1:
        - {algo: "lwh,pofd,ddpgfd", prior: "senavo,naive", seed: "0,1,2"}
        - {algo: a3c, seed: "0,1,2"}
tracking:
  experiment: table1
