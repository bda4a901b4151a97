"""The algorithms, by ``algo.name``: each a module with a config dataclass and a runner.

To add one: write its module (config dataclass, ``make(config, ctxs) -> Runner`` for a
population of runs, or ``solo(make_one)`` around a single-run factory), its
``conf/algo/<name>.yaml`` (defaults: ``<name>_schema``), and register it below.
"""

from lwh.algos import ddpgfd, ddpgfd_config, lwh, lwh_config, lwh_factory, pofd
from lwh.algos.registry import (
    ALGOS,
    AlgoSpec,
    Lockstep,
    Runner,
    SoloRunner,
    check_population,
    register_algo,
    solo,
)
from lwh.runs.context import RunContext  # what a plugin's factory takes, one per member

# LwH and A3C compute on numpy or torch (the sync runner, lwh_config.check says what else).
ON_ANY = ("numpy", "torch")
# A3C: the same learner with no prior (pi_b = pi_theta).
for _defaults in (lwh.LwHConfig(), lwh.LwHConfig(name="a3c", use_prior=False)):
    register_algo(
        _defaults.name,
        _defaults,
        lwh_factory.make_runner,
        lwh_config.check,
        lwh.shareable,
        ON_ANY,
        lwh.member_bytes,
        lwh.supports_pbt,
    )
del _defaults
register_algo("pofd", pofd.POfDConfig(), pofd.make_runner, pofd.check, lwh.shareable)
register_algo("ddpgfd", ddpgfd_config.DDPGfDConfig(), ddpgfd.make_runner, ddpgfd_config.check)
# DDPG (Lillicrap et al. 2016): DDPGfD without demonstrations, 1-step loss, no L2, uniform replay.
register_algo("ddpg", ddpgfd_config.plain_ddpg(), ddpgfd.make_runner, ddpgfd_config.check)

__all__ = [
    "ALGOS",
    "AlgoSpec",
    "Lockstep",
    "RunContext",
    "Runner",
    "SoloRunner",
    "check_population",
    "register_algo",
    "solo",
]
