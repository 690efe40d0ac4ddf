"""The named hierarchies (leader + follower law + residual) that the comparison recipes put side by side.

``paper``: the shipped paper leader, backward-difference feed-forward, the paper's triangle residual;
``formation-aware``: the leader shipped for the formation under its feasibility limit, intent feed-forward, its own
residual (the ``disturbed`` one under a disturbance); ``accel-aware``: the leader and residual shipped for a follower
acceleration limit, square-root feedback; ``link-aware``: the formation-aware leader broadcasting its plan, the
``kalman`` estimator and the disturbance observer, the residual trained on that stack (docs/hierarchy.md,
docs/acceleration.md, docs/link.md).
"""
from __future__ import annotations

from pathlib import Path

from .agents.followers import load_follower_policy, shipped_followers_path
from .agents.leader import leader_feasibility, make_leader_policy
from .config import ControlConfig, FollowerConfig, FormationConfig, FormationEnvConfig, disturbance_preset

HIERARCHIES = ("paper", "formation-aware")
ACCEL_HIERARCHY = "accel-aware"
LINK_HIERARCHY = "link-aware"
LINK_TAG = "_kalman_plan_dob"
ALL_HIERARCHIES = (*HIERARCHIES, ACCEL_HIERARCHY, LINK_HIERARCHY)


def shipped_residual(formation: str, hierarchy: str, trained_under: str, leader_accel: float | None) -> Path:
    """The residual shipped for ``hierarchy`` on ``formation``: the paper's triangle residual (deployed on any
    formation of 3), the link stack's, or the formation-aware one trained under ``trained_under`` (and
    ``leader_accel``)."""
    if hierarchy == "paper":
        return shipped_followers_path("triangle")
    if hierarchy == LINK_HIERARCHY:
        return shipped_followers_path(formation, "formation-aware", "disturbed", None, LINK_TAG)
    return shipped_followers_path(formation, "formation-aware", trained_under, leader_accel)


def stack(formation: str, hierarchy: str, condition: str, follower_accel: float | None, stack_accel: float | None,
          device, residual: Path | None = None) -> tuple:
    """``(leader, config, policy, residual file)`` of one hierarchy: its leader, its HM-DRL env config (the
    residual's control fields applied) under ``condition`` and the followers' limit ``follower_accel`` (``None``:
    unlimited), its residual policy and the file it came from (``residual`` overrides its own). The accel-aware hierarchy is the stack shipped for ``stack_accel``."""
    kind = "shipped" if hierarchy == "paper" else "formation-aware"
    leader_accel = stack_accel if hierarchy == ACCEL_HIERARCHY else None
    disturbance = condition if condition in ("nominal", "disturbed", "harsh") else "nominal"
    trained_under = "disturbed" if disturbance == "harsh" else disturbance          # none is trained on harsh
    link = hierarchy == LINK_HIERARCHY
    residual = residual or shipped_residual(formation, hierarchy, trained_under, leader_accel)
    policy = load_follower_policy(residual, device=device)
    control = ControlConfig(ff_source="backward" if hierarchy == "paper" else "intent")
    if link:
        control = control.replace(leader_estimator="kalman", leader_plan=True, disturbance_observer=True,
                                  observer_lag_tau=disturbance_preset(disturbance).lag_tau)
    control = policy.residual_control(control)
    if hierarchy == ACCEL_HIERARCHY:
        control = control.replace(feedback="sqrt", law_accel=0.0 if follower_accel else stack_accel)
    base = FormationEnvConfig(formation=FormationConfig(name=formation),
                              feasibility=leader_feasibility(kind, formation=formation, follower_accel=leader_accel),
                              disturbance=disturbance_preset(disturbance),
                              follower=FollowerConfig(max_accel=follower_accel or 0.0))
    leader = make_leader_policy(kind, device=device, formation=formation, follower_accel=leader_accel)
    return leader, base.replace(control=control), policy, residual
