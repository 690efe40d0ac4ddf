"""HHy-PIDRL: hierarchical hybrid physics-informed DRL formation control, on TorchRL.

The public API: the batched environments and their factories, the observation transforms, the
typed configs, and the shipped leader policy. Importing it registers the Gymnasium ids
``hhypidrl/LeaderNav-v0`` and ``hhypidrl/Formation-v0`` (:mod:`hhypidrl.gym`).
"""
from .agents import load_leader_policy
from .config import (ControlConfig, FollowerConfig, FollowerRewardConfig, FormationConfig, FormationEnvConfig,
                     LeaderConfig, LeaderEnvConfig, LeaderRewardConfig, LeaderSACConfig, WorldConfig)
from .envs import AckermannNavEnv, FormationEnv, make_formation_env, make_leader_env
from . import gym as _gym  # noqa: F401  (registers the Gymnasium ids; entry-point strings only)

__version__ = "0.1.0"

__all__ = ["AckermannNavEnv", "FormationEnv", "make_leader_env", "make_formation_env", "load_leader_policy",
           "WorldConfig", "LeaderConfig", "LeaderRewardConfig", "LeaderEnvConfig", "LeaderSACConfig",
           "FollowerConfig", "FormationConfig", "ControlConfig", "FollowerRewardConfig", "FormationEnvConfig"]
