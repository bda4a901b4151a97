"""DDPGfD's and DDPG's config (the only place their defaults live, and the schema that
``conf/algo/ddpgfd.yaml`` and ``ddpg.yaml`` are validated against) and the settings that
cannot work together; the learner is :mod:`lwh.algos.ddpgfd`."""

from __future__ import annotations

from dataclasses import dataclass, field

from lwh.runs.context import RunContext


@dataclass
class DDPGfDConfig:
    """DDPGfD's hyperparameters; the only place their defaults live (``conf/algo/ddpgfd.yaml``
    and ``ddpg.yaml`` name this schema).

    The paper publishes none of them (its Sec. IV names DDPGfD only); each default below is
    marked with where it comes from: [V17] Vecerik et al. 2017, [L16] Lillicrap et al. 2016
    (DDPG), [S16] Schaul et al. 2016 (prioritized replay), [SPEC] SPEC section 5's common
    choices, [here] chosen here (and why).

    Attributes:
        use_demos: False gives plain DDPG (no demonstrations; ``algo=ddpg``).
        demo_transitions: demonstration transitions from the prior [SPEC: 1e6, ~1500 episodes].
        hidden: widths of the actor's and the critic's hidden layers [here: 256-256, the
            common DDPG/TD3 size; the critic takes (obs, action) at its input].
        actor_lr, critic_lr: Adam step sizes [SPEC, L16: 1e-4 and 1e-3].
        tau: Polyak rate of the target nets [SPEC: 1e-3..5e-3; here 5e-3].
        gamma: discount [here: 0.99, LwH's].
        batch_size: transitions per update and member [SPEC: 64-256; L16: 64].
        n_step: n of the n-step return [V17, SPEC: 10].
        lambda_n: weight of the n-step loss [SPEC: 1].
        l2: L2 regularisation of both networks, as Adam's weight decay [SPEC: 1e-5].
        lambda_a: weight of ||grad_a Q||^2 in the priority [V17 names it lambda_3; here 1].
        priority_eps: eps added to every priority [here: 1e-3].
        demo_bonus: eps_D added to a demonstration's priority [SPEC: 1].
        per_alpha: priority exponent [SPEC: 0.4]; 0 samples uniformly.
        per_beta: importance-sampling exponent at the start, annealed linearly to 1 over
            ``per_beta_steps`` env steps [SPEC: 0.6 -> 1]; 0 turns the weights off.
        per_beta_steps: env steps of that annealing [here: 1.4e7, the paper's T_max].
        buffer_size: agent transitions kept (FIFO), besides the demonstrations, which are
            never evicted [here: 1e6].
        updates_per_step: gradient updates per env step, over all envs (the update-to-data
            ratio) [here: 1/16, one update per step of the 16 envs; see docs/benchmarks.md].
        learning_starts: agent env steps taken with uniformly random actions before the
            first update [here: 1e4].
        pretrain_updates: updates on the demonstrations alone before the first env step
            [V17: optional; here 0].
        noise: ``gaussian`` or ``ou`` exploration noise on the actor's action [L16: OU;
            here gaussian, the later standard (Fujimoto et al. 2018)].
        noise_std: its standard deviation [here: 0.1]; ``ou_theta``: OU's mean reversion.
    """

    name: str = "ddpgfd"
    use_demos: bool = True
    demo_transitions: int = 1_000_000
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    tau: float = 0.005
    gamma: float = 0.99
    batch_size: int = 64
    n_step: int = 10
    lambda_n: float = 1.0
    l2: float = 1e-5
    lambda_a: float = 1.0
    priority_eps: float = 1e-3
    demo_bonus: float = 1.0
    per_alpha: float = 0.4
    per_beta: float = 0.6
    per_beta_steps: int = 14_000_000
    buffer_size: int = 1_000_000
    updates_per_step: float = 0.0625
    learning_starts: int = 10_000
    pretrain_updates: int = 0
    noise: str = "gaussian"
    noise_std: float = 0.1
    ou_theta: float = 0.15

    def __post_init__(self) -> None:
        if self.noise not in ("gaussian", "ou"):
            raise ValueError(f"algo.noise={self.noise!r} is not allowed; choose one of ['gaussian', 'ou']")
        positive = ("actor_lr", "critic_lr", "tau", "updates_per_step")
        for key in positive:
            if not getattr(self, key) > 0:
                raise ValueError(f"algo.{key}={getattr(self, key)!r} must be > 0")
        at_least = {"demo_transitions": 1, "batch_size": 1, "n_step": 1, "buffer_size": 1}
        at_least |= {"learning_starts": 0, "pretrain_updates": 0, "per_beta_steps": 1}
        for key in ("lambda_n", "l2", "lambda_a", "priority_eps", "demo_bonus", "per_alpha", "noise_std"):
            at_least[key] = 0
        for key, low in at_least.items():
            if getattr(self, key) < low:
                raise ValueError(f"algo.{key}={getattr(self, key)!r} must be >= {low}")
        for key in ("gamma", "tau", "per_beta", "ou_theta"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(f"algo.{key}={getattr(self, key)!r} must lie in [0, 1]")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"algo.hidden={list(self.hidden)!r} must be a non-empty list of widths >= 1")


def plain_ddpg() -> DDPGfDConfig:
    """``algo=ddpg``'s defaults: DDPG as Lillicrap et al. 2016 (no demonstrations, the 1-step
    loss alone, no L2, uniform replay); every other key as DDPGfD's."""
    return DDPGfDConfig(
        name="ddpg", use_demos=False, n_step=1, lambda_n=0.0, l2=0.0, lambda_a=0.0, demo_bonus=0.0,
        per_alpha=0.0, per_beta=0.0,
    )  # fmt: skip


def check(cfg: DDPGfDConfig, ctx: RunContext) -> None:
    """Settings that cannot work together (raised before anything is written)."""
    if cfg.use_demos and ctx.prior == "none":
        raise ValueError(
            f"algo={cfg.name} learns from demonstrations and prior=none gives none; set "
            "prior=senavo or prior=naive (the demonstrator), or use algo=ddpg for DDPG without them"
        )
    if not cfg.use_demos and ctx.prior != "none":
        raise ValueError(
            f"algo={cfg.name} learns without demonstrations; drop prior={ctx.prior} (it would be ignored)"
        )
    if cfg.pretrain_updates and not cfg.use_demos:
        raise ValueError(
            f"algo.pretrain_updates={cfg.pretrain_updates} pre-trains on demonstrations; "
            f"algo={cfg.name} has none"
        )
    if cfg.use_demos and not ctx.sigma_h > 0:
        raise ValueError(f"sigma_h={ctx.sigma_h!r} must be > 0")
    if cfg.buffer_size < ctx.num_envs:
        raise ValueError(
            f"algo.buffer_size={cfg.buffer_size} must hold a step of train.num_envs ({ctx.num_envs})"
        )
