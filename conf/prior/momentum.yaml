# MountainCarContinuous-v0's scripted helper (env=gym env.id=MountainCarContinuous-v0):
# push in the direction of the velocity, a Gaussian of std sigma_h around it.
name: momentum
