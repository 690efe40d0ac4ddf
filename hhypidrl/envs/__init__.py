"""Batched TorchRL environments and the factories that stack their transforms."""
from .factory import make_formation_env, make_leader_env
from .formation import FOLLOWER_REWARD_TERMS, FormationEnv
from .leader import REWARD_TERMS, AckermannNavEnv

__all__ = ["AckermannNavEnv", "REWARD_TERMS", "make_leader_env", "FormationEnv", "FOLLOWER_REWARD_TERMS",
           "make_formation_env"]
