"""UAV deconfliction environment (IFDS flow field, dynamic 3D obstacles) and GNSS spoofing attacks.

No torch import anywhere in this package.
"""

from gymnasium.envs.registration import register, registry

from .config import ConfigError, EnvConfig
from .planner import IFDSPlanner
from .row_attacks import RowBiasAttack, RowScheduleAttack
from .spoofing import (
    DynamicLuringAttack,
    DynamicSpoofing,
    FixedBiasAttack,
    FixedSpoofing,
    SpoofingWrapper,
    VectorSpoofingWrapper,
    dynamic_spoofing,
    fixed_spoofing,
)
from .uav_env import UAVDeconflictionEnv
from .vector_env import UAVDeconflictionVectorEnv

ENV_ID = "UAVDeconfliction-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="envs.uav_env:UAVDeconflictionEnv",
        vector_entry_point="envs.vector_env:UAVDeconflictionVectorEnv",
        max_episode_steps=None,
    )

__all__ = [
    "ENV_ID",
    "ConfigError",
    "DynamicLuringAttack",
    "DynamicSpoofing",
    "EnvConfig",
    "FixedBiasAttack",
    "RowBiasAttack",
    "RowScheduleAttack",
    "FixedSpoofing",
    "IFDSPlanner",
    "SpoofingWrapper",
    "UAVDeconflictionEnv",
    "UAVDeconflictionVectorEnv",
    "VectorSpoofingWrapper",
    "dynamic_spoofing",
    "fixed_spoofing",
]
