"""Batched TorchRL environments."""
from .leader import REWARD_TERMS, AckermannNavEnv
from .factory import make_leader_env

__all__ = ["AckermannNavEnv", "REWARD_TERMS", "make_leader_env"]
