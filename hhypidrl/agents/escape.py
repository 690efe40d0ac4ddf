"""A scripted escape on top of a learned leader, for the starts it loses under its followers' acceleration limit.

A leader that starts near an edge, heading out, with the target behind, must turn round within a few metres. Under
the acceleration limit a slot's velocity may change only a little per step, so the learned policy's quick turn
is slowed until the leader crosses the edge (docs/acceleration.md). The escape does what an Ackermann driver does
there: stop while steering to full lock toward the target's side (at ``v = 0`` no slot moves), then turn slowly at
``cruise_speed``. It acts only while the state is such a start (:func:`edge_escape_action`), so the policy drives
everywhere else and takes over once the heading no longer points out of the world. It reads only the normalised
observation (with ``feasibility.observe``, whose first extra value is the steering angle), so the wrapped policy
works wherever the policy does: the leader env, the formation env, the Gym wrapper.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn

from ..config import ConfigError, EdgeEscapeConfig, FeasibilityConfig, LeaderConfig, LeaderEnvConfig, WorldConfig
from ..geometry import wrap_angle
from ..observations import leader_obs_scale
from ..spawn import EDGE_NORMALS, nearest_edge


def edge_escape_action(obs: torch.Tensor, world: WorldConfig, robot: LeaderConfig,
                       cfg: EdgeEscapeConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the escape acts ``[...]`` and its action ``[..., 2]`` for normalised leader observations ``[..., >= 9]``
    (the paper's 8 values, then ``phi / phi_max``).

    It acts where the leader is within ``cfg.zone`` of the nearest edge, heading within ``cfg.cone`` of its outward
    normal, slower than ``cfg.max_speed``, with the target behind (``|psi| > pi / 2``). Its action steers to full
    lock toward the target's side (``sign psi``, left at ``psi = 0``) and brakes (``-1``) until the steering is
    past ``cfg.lock_share`` of ``max_steer``, then accelerates at ``cfg.accel`` up to ``cfg.cruise_speed`` and
    holds it (``0``)."""
    raw = obs[..., :8] * leader_obs_scale(world, robot).to(obs)
    x, y, theta, v, psi = raw[..., 0], raw[..., 1], raw[..., 2], raw[..., 3], raw[..., 7]
    phi = obs[..., 8] * robot.max_steer
    near, side = nearest_edge(x, y, world.width, world.height)
    off = wrap_angle(theta - EDGE_NORMALS.to(obs)[side])
    on = (near <= cfg.zone) & (off.abs() <= cfg.cone) & (v < cfg.max_speed) & (psi.abs() > math.pi / 2)
    steer = torch.where(psi >= 0, 1.0, -1.0).to(obs)
    accel = torch.where(phi.abs() < cfg.lock_share * robot.max_steer, torch.full_like(v, -1.0),
                        torch.where(v < cfg.cruise_speed, torch.full_like(v, cfg.accel), torch.zeros_like(v)))
    return on, torch.stack((accel, steer), -1)


class EdgeEscape(nn.Module):
    """``policy`` with :func:`edge_escape_action` in place of its action where the escape acts; reads and writes
    what the policy does (``"observation"`` -> ``"action"``). ``env_cfg`` is the leader env the policy drives in;
    its limit must be observed (``feasibility.observe``) for the steering angle."""

    def __init__(self, policy: nn.Module, env_cfg: LeaderEnvConfig, cfg: EdgeEscapeConfig | None = None):
        super().__init__()
        if not env_cfg.feasibility.observe:
            raise ConfigError("EdgeEscape reads the steering angle from the observation: the leader must observe "
                              "its limit (FeasibilityConfig.observe = True, sac_leader.py --observe-limit)")
        self.policy, self.env_cfg, self.cfg = policy, env_cfg, cfg or EdgeEscapeConfig()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        on, action = edge_escape_action(tensordict.get("observation"), self.env_cfg.world, self.env_cfg.robot,
                                        self.cfg)
        tensordict.set("action", torch.where(on.unsqueeze(-1), action.to(tensordict.get("action")),
                                             tensordict.get("action")))
        return tensordict


def with_edge_escape(policy: nn.Module, world: WorldConfig, robot: LeaderConfig, feasibility: FeasibilityConfig,
                     cfg: EdgeEscapeConfig | None = None) -> tuple[EdgeEscape, FeasibilityConfig]:
    """``policy`` with the escape on top, and the limit to drive it under: ``feasibility`` with its axis fallback on
    (``accel_axis_fallback``), without which the policy that takes over after the escape's full-lock turn stays
    trapped in it (docs/acceleration.md). A :class:`ConfigError` where the leader does not observe an acceleration
    limit."""
    if not (feasibility.accel_enabled and feasibility.observe):
        raise ConfigError("the edge escape needs a leader that observes an acceleration limit")
    feasibility = feasibility.replace(accel_axis_fallback=True)
    return EdgeEscape(policy, LeaderEnvConfig(world=world, robot=robot, feasibility=feasibility), cfg), feasibility
