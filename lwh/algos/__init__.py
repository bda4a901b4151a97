"""The algorithms, by ``algo.name``: each a module with a config dataclass and a runner.

To add one: write its module (config dataclass, ``make(config, ctx) -> Runner``), its
``conf/algo/<name>.yaml`` (defaults: ``<name>_schema``), and register it below.
"""

from lwh.algos import lwh
from lwh.algos.registry import ALGOS, AlgoSpec, RunContext, Runner, register_algo

register_algo("lwh", lwh.LwHConfig(), lwh.make_runner, lwh.check)
# A3C: the same learner with no prior (pi_b = pi_theta).
register_algo("a3c", lwh.LwHConfig(name="a3c", use_prior=False), lwh.make_runner, lwh.check)

__all__ = ["ALGOS", "AlgoSpec", "RunContext", "Runner", "register_algo"]
