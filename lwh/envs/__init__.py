"""The UAV navigation simulator (SPEC sections 1-2), registered as ``lwh/UavNav-v0``.

>>> import gymnasium as gym, lwh.envs
>>> env = gym.make("lwh/UavNav-v0", preset="paper", reward="sparse")
>>> vec = gym.make_vec("lwh/UavNav-v0", num_envs=16, vectorization_mode="vector_entry_point")
"""

from __future__ import annotations

import gymnasium as gym

from lwh.envs.params import PRESETS, NavParams, make_params
from lwh.envs.rewards import REWARD_SCHEMES
from lwh.envs.scenario import Scenario, sample_task, validate_scenario
from lwh.envs.single_env import UavNavEnv
from lwh.envs.vector_env import UavNavVectorEnv

ENV_ID = "lwh/UavNav-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="lwh.envs.single_env:UavNavEnv",
        vector_entry_point="lwh.envs.vector_env:UavNavVectorEnv",
        # The step limit lives in the simulator (max_steps) so that all presets differ only
        # by parameters; gymnasium's TimeLimit wrapper is not added.
        max_episode_steps=None,
        disable_env_checker=False,
    )

__all__ = [
    "ENV_ID",
    "PRESETS",
    "REWARD_SCHEMES",
    "NavParams",
    "Scenario",
    "UavNavEnv",
    "UavNavVectorEnv",
    "make_params",
    "sample_task",
    "validate_scenario",
]
