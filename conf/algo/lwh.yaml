# LwH (Sec. III-B, Algorithm 1): behaviour policy = learned x prior Gaussian.
name: lwh
runner: sync          # sync: J envs in one vector env; async: J worker processes (the paper's A3C)
use_prior: true
lr: 1.0e-4            # Adam, amsgrad
amsgrad: true
t_max: 20
gamma: 0.99
gae_lambda: 1.0       # tau of the released code
entropy_coef: 0.01
value_coef: 0.5
max_grad_norm: 0.0    # 0 = no clipping (released code)
decay_target: variance   # variance (released code) | std (the paper's wording)
decay_clock: worker      # worker: t = T / J (released code) | global: t = T
logprob: behaviour       # behaviour: -log pi_b * A (released code) | learned: -log pi_theta * A (eq. 19)
minibatches: 4        # sync runner: optimizer steps per J x t_max rollout (J = A3C's count)
