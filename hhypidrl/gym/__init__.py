"""Gymnasium front doors, registered on ``import hhypidrl`` (or ``import hhypidrl.gym``):

- ``hhypidrl/LeaderNav-v0`` (:class:`~hhypidrl.gym.leader.LeaderNavEnv`): one leader world, ``Box(8)``
  normalised observation, ``Box(-1, 1, (2,))`` action; ``gymnasium.make_vec(..., num_envs=B)`` gives
  :class:`~hhypidrl.gym.leader.LeaderNavVectorEnv`, ``B`` worlds in one batched torch env.
- ``hhypidrl/Formation-v0`` (:class:`~hhypidrl.gym.formation.FormationGymEnv`): the followers' residual
  task as one centralised agent with the trained leader inside.

Registration only records entry-point strings: no env is built and no torch work happens at import.
The PettingZoo view of the followers is :mod:`hhypidrl.pettingzoo`.
"""
from __future__ import annotations

import gymnasium

LEADER_NAV_ID = "hhypidrl/LeaderNav-v0"
FORMATION_ID = "hhypidrl/Formation-v0"

_ENTRY_POINTS = {
    LEADER_NAV_ID: ("hhypidrl.gym.leader:LeaderNavEnv", "hhypidrl.gym.leader:LeaderNavVectorEnv"),
    FORMATION_ID: ("hhypidrl.gym.formation:FormationGymEnv", "hhypidrl.gym.formation:FormationVectorEnv"),
}


def register_envs() -> None:
    """Register the ids with Gymnasium (again is a no-op). The episode limit is the env's own
    (``world.max_steps``, reported as ``truncated``), so no ``TimeLimit`` wrapper is added."""
    for env_id, (entry, vector_entry) in _ENTRY_POINTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=entry, vector_entry_point=vector_entry)


register_envs()
