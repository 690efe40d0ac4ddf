"""Agent builders from TorchRL parts, and the shipped leader policy."""
from .leader import SHIPPED_LEADER, load_leader_policy
from .sac import SACAgent, make_actor, make_sac_agent

__all__ = ["SACAgent", "make_actor", "make_sac_agent", "load_leader_policy", "SHIPPED_LEADER"]
