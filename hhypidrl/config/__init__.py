"""Typed, validated configs with the paper's (SPEC.md) values as defaults."""
from .base import Config, ConfigError, describe, param
from .leader import (ESCAPE_TRIGGERS, LEADER_PRESETS, BeamPlanConfig, EdgeEscapeConfig, LeaderConfig, LeaderEnvConfig,
                     LeaderRewardConfig, LeaderSACConfig, WallShieldConfig, WorldConfig)

__all__ = ["Config", "ConfigError", "describe", "param", "ESCAPE_TRIGGERS", "EdgeEscapeConfig", "WorldConfig",
           "LeaderConfig", "LeaderRewardConfig", "LeaderEnvConfig", "LeaderSACConfig", "LEADER_PRESETS",
           "WallShieldConfig", "BeamPlanConfig"]
from .formation import FeasibilityConfig, FormationConfig, RandomFormationConfig
from .follower import ControlConfig, FollowerConfig, FollowerRewardConfig, FormationEnvConfig

__all__ += ["FollowerConfig", "FormationConfig", "RandomFormationConfig", "FeasibilityConfig", "ControlConfig", "FollowerRewardConfig",
            "FormationEnvConfig"]
from .disturbance import DISTURBANCE_PRESETS, DisturbanceConfig, disturbance_preset, scaled_disturbance

__all__ += ["DisturbanceConfig", "DISTURBANCE_PRESETS", "disturbance_preset", "scaled_disturbance"]
