"""LwH's config (Table II and the SPEC section 4 switches: the only place its defaults live,
and the schema its ``conf/algo/lwh.yaml`` is validated against) and the settings that
cannot work together. A3C and POfD run on the same learner with it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lwh.runs.context import RunContext
from lwh.runs.fields import neutral


@dataclass
class LwHConfig:
    """Hyperparameters (Table II) and the SPEC section 4 switches; the only place their
    defaults live (``conf/algo/lwh.yaml`` and ``a3c.yaml`` name this schema).

    Attributes:
        runner: ``sync``: J envs in one process, batched acting; ``async``: J worker
            processes sharing the model and Adam, the paper's literal A3C.
        use_prior: False gives A3C (behaviour policy = learned policy).
        update: how a rollout of J worker segments becomes optimizer steps (sync runner):
            ``sequential``: one Adam step per segment, each on the parameters the previous
            step left; ``a3c``: each segment's gradient at the parameters that collected it
            (an A3C worker's local copy), applied one after another.
        minibatches: optimizer steps per rollout; None (default) = J, one per worker
            segment, A3C's count. Fewer steps group the segments (J must then be a multiple
            for ``update=a3c``).
        decay_target: the prior's ``variance`` (released code) or ``std`` (the paper's
            wording) is multiplied by ``1 + beta * (t - 1)``.
        decay_clock: ``worker``: t counts the steps of one worker, T / J (released code);
            ``global``: t counts all steps T.
        logprob: the policy gradient uses log pi_b (``behaviour``, released code) or
            log pi_theta (``learned``, eq. 19 as printed).
        max_grad_norm: clip each step's gradient to this L2 norm; 0: no clipping (released code).
        policy_loss: ``a2c``: the released code's policy gradient, one pass over each rollout
            (LwH, A3C); ``ppo``: PPO's clipped surrogate (Schulman et al. 2017), the
            learner SPEC section 5 offers POfD as an option (Kang et al. used TRPO/PPO):
            ``ppo_epochs`` passes over each rollout, each in ``minibatches`` shuffled
            minibatches, ratio ``pi/pi_old`` clipped to ``1 +- ppo_clip``.
        ppo_epochs: PPO's passes over each rollout [SB3's default 10; here 4].
        ppo_clip: PPO's clip range epsilon [0.2, Schulman et al.].
        ppo_normalize_advantages: PPO standardises each minibatch's advantages [true, as
            SB3 and the PPO baselines do].
        learner: ``handwritten``: the hand-derived backward pass and loss gradient
            (``lwh.algos.actor_critic``, ``lwh.algos.handwritten``); ``autograd``: the network as a
            torch module and the loss as a function, gradients by ``torch.func``
            (``lwh.algos.learner``). The same mathematics (``tests/test_learner_fixture.py``),
            another computation: its runs are keyed apart.
        compile: the autograd learner compiles its gradient and its acting forward pass
            (``torch.compile``); false: eager (the tests).
        hidden: the trunk's widths, joined by ``-`` (autograd learner; Fig. 2's
            ``256-256-128-128``; a comma would make a Hydra sweep).
        activation: the trunk's activation (autograd learner; ``lwh.algos.network.ACTIVATIONS``).
        layer_norm: LayerNorm after each trunk layer, before its activation (autograd learner).
        reward_scale: every reward the learner learns from (POfD's bonus included) is
            multiplied by this before the advantages and value targets. Logged returns stay
            in the task's units; ``loss/value`` and ``loss/policy`` are in the scaled ones.
            1 (default): the paper, which names no scaling. Scaling shrinks the value loss
            and the policy gradient against the entropy bonus; with a dense reward
            (Fig. 8: returns -2097 to +1038) the value loss otherwise dominates the trunk
            the heads share.
    """

    name: str = "lwh"
    runner: str = "sync"
    use_prior: bool = True
    update: str = "sequential"
    minibatches: int | None = None
    lr: float = 1e-4
    amsgrad: bool = True
    t_max: int = 20
    gamma: float = 0.99
    gae_lambda: float = 1.0
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.0
    decay_target: str = "variance"
    decay_clock: str = "worker"
    logprob: str = "behaviour"
    # Added after the first runs were keyed: at these values they leave the run key alone.
    policy_loss: str = neutral("a2c")
    ppo_epochs: int = neutral(4)
    ppo_clip: float = neutral(0.2)
    ppo_normalize_advantages: bool = neutral(True)
    reward_scale: float = neutral(1.0)
    learner: str = neutral("handwritten")
    compile: bool = neutral(True)
    hidden: str = neutral("256-256-128-128")
    activation: str = neutral("leaky_relu")
    layer_norm: bool = neutral(False)

    def __post_init__(self) -> None:
        choices = {
            "runner": ("sync", "async"),
            "update": ("sequential", "a3c"),
            "decay_target": ("variance", "std"),
            "decay_clock": ("worker", "global"),
            "logprob": ("behaviour", "learned"),
            "policy_loss": ("a2c", "ppo"),
            "learner": ("handwritten", "autograd"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ValueError(
                    f"algo.{key}={getattr(self, key)!r} is not allowed; choose one of {sorted(allowed)}"
                )
        lows = {"lr": 0.0, "t_max": 1, "minibatches": 1}
        lows |= {"max_grad_norm": 0.0, "entropy_coef": 0.0, "value_coef": 0.0, "ppo_epochs": 1}
        for key, low in lows.items():
            value = getattr(self, key)
            if value is not None and (value < low or (key == "lr" and value == low)):
                raise ValueError(f"algo.{key}={value!r} must be {'>' if key == 'lr' else '>='} {low}")
        for key in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(f"algo.{key}={getattr(self, key)!r} must lie in [0, 1]")
        if not 0.0 < self.ppo_clip < 1.0:
            raise ValueError(f"algo.ppo_clip={self.ppo_clip!r} must lie in (0, 1)")
        if not (self.reward_scale > 0.0 and math.isfinite(self.reward_scale)):
            raise ValueError(f"algo.reward_scale={self.reward_scale!r} must be a finite number > 0")
        widths = hidden_widths(self.hidden)
        if self.learner == "handwritten":
            network = {
                "hidden": (widths, hidden_widths("256-256-128-128")),
                "activation": (self.activation, "leaky_relu"),
                "layer_norm": (self.layer_norm, False),
            }
            for key, (value, fig2) in network.items():
                if value != fig2:
                    raise ValueError(
                        f"algo.{key}={getattr(self, key)!r} needs algo.learner=autograd; the hand-derived "
                        "learner has Fig. 2's network only"
                    )
        from lwh.algos.network import ACTIVATIONS  # torch: only where a config is checked

        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"algo.activation={self.activation!r} is not allowed; choose one of {sorted(ACTIVATIONS)}"
            )


def hidden_widths(text: str) -> tuple[int, ...]:
    """``algo.hidden``'s widths: integers >= 1 joined by ``-``.

    Raises:
        ValueError: anything else, naming the value.
    """
    try:
        widths = tuple(int(w) for w in str(text).split("-"))
    except ValueError:
        widths = ()
    if not widths or any(w < 1 for w in widths):
        raise ValueError(f"algo.hidden={text!r} must be widths >= 1 joined by '-', e.g. '256-256-128-128'")
    return widths


def check(cfg: LwHConfig, ctx: RunContext) -> None:
    """Settings that cannot work together (raised before anything is written)."""
    if cfg.use_prior and ctx.prior == "none":
        raise ValueError(f"algo={cfg.name} needs a prior; choose prior=senavo or prior=naive (or algo=a3c)")
    if not cfg.use_prior and ctx.prior != "none":
        raise ValueError(
            f"algo={cfg.name} learns without a prior; drop prior={ctx.prior} (it would be ignored)"
        )
    if cfg.use_prior and not ctx.sigma_h > 0:
        raise ValueError(f"sigma_h={ctx.sigma_h!r} must be > 0")
    if cfg.minibatches is not None and cfg.runner == "async":
        raise ValueError(
            f"algo.minibatches={cfg.minibatches} applies to the sync runner; each async worker "
            "steps once per segment"
        )
    if cfg.minibatches is not None and cfg.minibatches > ctx.num_envs and cfg.policy_loss != "ppo":
        raise ValueError(
            f"algo.minibatches={cfg.minibatches} must be <= train.num_envs ({ctx.num_envs}): "
            "one step per worker segment at most"
        )
    if not ctx.engine.is_numpy and cfg.runner == "async":
        raise ValueError(
            f"engine={ctx.engine.name} runs the sync runner; algo.runner=async (worker processes) is numpy's"
        )
    if not ctx.engine.is_numpy and cfg.policy_loss == "ppo":
        raise ValueError(f"algo.policy_loss=ppo runs on engine=numpy, not engine={ctx.engine.name}")
    if cfg.policy_loss == "ppo" and cfg.runner == "async":
        raise ValueError("algo.policy_loss=ppo runs on the sync runner; drop algo.runner=async")
    if cfg.policy_loss == "ppo" and cfg.update == "a3c":
        raise ValueError(
            "algo.policy_loss=ppo makes its own minibatches (algo.minibatches, algo.ppo_epochs); "
            "drop algo.update=a3c"
        )
    if cfg.policy_loss == "ppo" and ctx.num_envs * cfg.t_max < num_groups(cfg, ctx.num_envs):
        raise ValueError(
            f"algo.minibatches={num_groups(cfg, ctx.num_envs)} exceeds the rollout's "
            f"{ctx.num_envs * cfg.t_max} samples (train.num_envs x algo.t_max)"
        )
    groups = num_groups(cfg, ctx.num_envs)
    if cfg.runner == "sync" and cfg.update == "a3c" and ctx.num_envs % groups:
        raise ValueError(
            f"algo.update=a3c needs train.num_envs ({ctx.num_envs}) to be a multiple of "
            f"algo.minibatches ({groups})"
        )


def num_groups(cfg: LwHConfig, num_envs: int) -> int:
    """Optimizer steps per rollout: ``minibatches``, or J (A3C's count) when unset."""
    return num_envs if cfg.minibatches is None else cfg.minibatches
