# A standard gymnasium task with a continuous action box (the baselines' sanity checks):
#   python run.py env=gym env.id=Pendulum-v1 algo=ddpg train.num_envs=1 ...
# Actions are [-1, 1] for every algorithm, mapped onto the task's box; eval/success_rate
# counts episodes the task itself terminated (MountainCar's goal), eval/return is the score.
preset: gym
id: MountainCarContinuous-v0
