"""Two broken variants of LwH that ``run.py`` must refuse before anything is written: a loss
that forgets to reduce over the batch (``algo=lwh_sumless``) and a network that does not take
the task's observation (``algo=lwh_narrow``)."""

from __future__ import annotations

from dataclasses import dataclass

from lwh.algos import lwh, lwh_config, register_algo
from lwh.algos.learner import LossFn
from lwh.algos.lwh import LwHConfig, LwHRunner
from lwh.algos.network import ActorCriticNet


@dataclass
class SumlessConfig(LwHConfig):
    name: str = "lwh_sumless"
    learner: str = "autograd"


@dataclass
class NarrowConfig(LwHConfig):
    name: str = "lwh_narrow"
    learner: str = "autograd"


class SumlessRunner(LwHRunner):
    """Its loss returns one value a sample: not a scalar."""

    def make_loss(self) -> LossFn:
        base = super().make_loss()

        def loss(heads, batch, entropy_coef):
            total, info = base(heads, batch, entropy_coef)
            return total + 0.0 * heads.value, info  # (B,)

        return loss


class NarrowRunner(LwHRunner):
    """Its network takes one input more than the observation has."""

    def make_network(self):
        return ActorCriticNet(self.ctxs[0].obs_dim + 1, self.ctxs[0].act_dim)


register_algo("lwh_sumless", SumlessConfig(), SumlessRunner, lwh_config.check, lwh.shareable)
register_algo("lwh_narrow", NarrowConfig(), NarrowRunner, lwh_config.check, lwh.shareable)
