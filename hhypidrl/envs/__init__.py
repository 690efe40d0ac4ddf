"""Batched TorchRL environments."""
from .leader import REWARD_TERMS, AckermannNavEnv
from .factory import make_leader_env

__all__ = ["AckermannNavEnv", "REWARD_TERMS", "make_leader_env"]
from .formation import FOLLOWER_REWARD_TERMS, FormationEnv
from .factory import make_formation_env

__all__ += ["FormationEnv", "FOLLOWER_REWARD_TERMS", "make_formation_env"]
