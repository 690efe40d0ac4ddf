"""A scripted escape on top of a learned leader, for the starts it loses under its followers' acceleration limit.

A leader that starts near an edge, heading out, with the target behind, must turn round within a few metres. Under
the acceleration limit a slot's velocity may change only a little per step, so the learned policy's quick turn
is slowed until the leader crosses the edge (docs/acceleration.md). The escape does what an Ackermann driver does
there: stop while steering to full lock toward the target's side (at ``v = 0`` no slot moves), then turn slowly at
``cruise_speed``. It acts only while the state is such a start (:func:`edge_escape_action`), so the policy drives
everywhere else and takes over once the heading no longer points out of the world. It reads only the normalised
observation (with ``feasibility.observe``, whose first extra value is the steering angle), so the wrapped policy
works wherever the policy does: the leader env, the formation env, the Gym wrapper.

Where it acts is a choice (``EdgeEscapeConfig.trigger``). ``zone``: within a distance of an edge, heading out — a
geometric rule whose zone is a tuned number. ``predict``: wherever the policy itself, rolled forward with the
leader's model and its limit (:func:`rollout_leaves_world`), would leave the world before it reaches the target —
the backup-controller pattern of safety shields, with a horizon and no zone.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..config import ConfigError, EdgeEscapeConfig, FeasibilityConfig, LeaderConfig, LeaderEnvConfig, WorldConfig
from ..geometry import outside_world, wrap_angle
from ..kinematics import ackermann_step
from ..observations import leader_obs_scale, leader_raw_observation, leader_target, normalize_leader_observation
from ..spawn import EDGE_NORMALS, nearest_edge


def escape_gate(obs: torch.Tensor, world: WorldConfig, robot: LeaderConfig, cfg: EdgeEscapeConfig) -> torch.Tensor:
    """``[...]``: slower than ``cfg.max_speed`` with the target behind (``|psi| > pi / 2``), the states of both
    triggers, for normalised leader observations ``[..., >= 8]``."""
    raw = obs[..., :8] * leader_obs_scale(world, robot).to(obs)
    return (raw[..., 3] < cfg.max_speed) & (raw[..., 7].abs() > math.pi / 2)


def escape_command(obs: torch.Tensor, world: WorldConfig, robot: LeaderConfig, cfg: EdgeEscapeConfig) -> torch.Tensor:
    """The escape's action ``[..., 2]``: full lock toward the target's side (``sign psi``, left at ``psi = 0``),
    braking (``-1``) until the steering is past ``cfg.lock_share`` of ``max_steer``, then ``cfg.accel`` up to
    ``cfg.cruise_speed`` and ``0`` there."""
    raw = obs[..., :8] * leader_obs_scale(world, robot).to(obs)
    v, psi, phi = raw[..., 3], raw[..., 7], obs[..., 8] * robot.max_steer
    steer = torch.where(psi >= 0, 1.0, -1.0).to(obs)
    accel = torch.where(phi.abs() < cfg.lock_share * robot.max_steer, torch.full_like(v, -1.0),
                        torch.where(v < cfg.cruise_speed, torch.full_like(v, cfg.accel), torch.zeros_like(v)))
    return torch.stack((accel, steer), -1)


def edge_escape_action(obs: torch.Tensor, world: WorldConfig, robot: LeaderConfig,
                       cfg: EdgeEscapeConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the zone rule acts ``[...]`` and the escape's action ``[..., 2]`` (:func:`escape_command`) for
    normalised leader observations ``[..., >= 9]`` (the paper's 8 values, then ``phi / phi_max``).

    It acts in :func:`escape_gate`'s states within ``cfg.zone`` of the nearest edge, heading within ``cfg.cone``
    of its outward normal."""
    raw = obs[..., :8] * leader_obs_scale(world, robot).to(obs)
    x, y, theta = raw[..., 0], raw[..., 1], raw[..., 2]
    near, side = nearest_edge(x, y, world.width, world.height)
    off = wrap_angle(theta - EDGE_NORMALS.to(obs)[side])
    on = (near <= cfg.zone) & (off.abs() <= cfg.cone) & escape_gate(obs, world, robot, cfg)
    return on, escape_command(obs, world, robot, cfg)


def rollout_leaves_world(policy: nn.Module, obs: torch.Tensor, env_cfg: LeaderEnvConfig, horizon: int,
                         limit: nn.Module | None = None, features: nn.Module | None = None) -> torch.Tensor:
    """``[B]``: whether ``policy``, rolled forward deterministically for ``horizon`` steps from the normalised
    observations ``obs [B, 8 + n_features]`` with the leader's model (:func:`ackermann_step`) under the env's
    limit (``limit.limit``, a :class:`~hhypidrl.transforms.LeaderFeasibility`) and observing ``features.features``
    (a :class:`~hhypidrl.transforms.FeasibilityObservation`), leaves the world before it reaches the target. The
    motion it predicts is the one the env will run as long as nothing else acts; slots are
    ``env_cfg.feasibility.formation``'s."""
    world, robot = env_cfg.world, env_cfg.robot
    raw = obs[:, :8] * leader_obs_scale(world, robot).to(obs)
    x, y, th, v = raw[:, 0], raw[:, 1], raw[:, 2], raw[:, 3]
    target = leader_target(raw)
    phi = obs[:, 8] * robot.max_steer
    left = torch.zeros_like(x, dtype=torch.bool)
    rows = torch.arange(x.shape[0], device=obs.device)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(horizon):
            action = policy(TensorDict({"observation": obs}, batch_size=obs.shape[:1], device=obs.device))
            action = action.get("action").clamp(-1.0, 1.0)
            if limit is not None:
                action = limit.limit(action, v, phi)
            x, y, th, v, phi = ackermann_step(x, y, th, v, phi, action[:, 0], action[:, 1], dt=world.dt,
                                              wheelbase=robot.wheelbase, max_speed=robot.max_speed,
                                              max_accel=robot.max_accel, max_steer=robot.max_steer,
                                              max_steer_rate=robot.max_steer_rate)
            lobs = leader_raw_observation(x, y, th, v, target)
            out = outside_world(x, y, world.width, world.height)
            left[rows[out]] = True
            live = ~(out | (lobs[:, 6] < robot.target_radius))
            if not bool(live.all()):
                if not bool(live.any()):
                    break
                rows, x, y, th, v, phi, target, lobs = (t[live] for t in (rows, x, y, th, v, phi, target, lobs))
            obs = normalize_leader_observation(lobs, world, robot)
            if features is not None:
                obs = torch.cat((obs, features.features(v, phi)), -1)
    return left


class EdgeEscape(nn.Module):
    """``policy`` with :func:`escape_command` in place of its action where the escape acts (``cfg.trigger``: the
    zone rule of :func:`edge_escape_action`, or :func:`escape_gate` and :func:`rollout_leaves_world` over
    ``cfg.horizon``); reads and writes what the policy does (``"observation"`` -> ``"action"``). ``env_cfg`` is
    the leader env the policy drives in; its limit must be observed (``feasibility.observe``) for the steering
    angle."""

    def __init__(self, policy: nn.Module, env_cfg: LeaderEnvConfig, cfg: EdgeEscapeConfig | None = None):
        super().__init__()
        if not env_cfg.feasibility.observe:
            raise ConfigError("EdgeEscape reads the steering angle from the observation: the leader must observe "
                              "its limit (FeasibilityConfig.observe = True, sac_leader.py --observe-limit)")
        from ..transforms import FeasibilityObservation, LeaderFeasibility
        self.policy, self.env_cfg, self.cfg = policy, env_cfg, cfg or EdgeEscapeConfig()
        f, robot, world = env_cfg.feasibility, env_cfg.robot, env_cfg.world
        self.limit = LeaderFeasibility(f, robot, world)
        self.features = FeasibilityObservation(f, robot, world)

    def where(self, obs: torch.Tensor) -> torch.Tensor:
        """``[B]``: where the escape acts for normalised observations ``obs [B, >= 9]``."""
        world, robot, cfg = self.env_cfg.world, self.env_cfg.robot, self.cfg
        if cfg.trigger == "zone":
            return edge_escape_action(obs, world, robot, cfg)[0]
        on = escape_gate(obs, world, robot, cfg)
        rows = on.nonzero().view(-1)
        if rows.numel():
            on[rows] = rollout_leaves_world(self.policy, obs[rows], self.env_cfg, cfg.horizon, self.limit,
                                            self.features)
        return on

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        on = self.where(obs)
        tensordict = self.policy(tensordict)
        action = escape_command(obs, self.env_cfg.world, self.env_cfg.robot, self.cfg)
        tensordict.set("action", torch.where(on.unsqueeze(-1), action.to(tensordict.get("action")),
                                             tensordict.get("action")))
        return tensordict


def escape_summary(cfg: EdgeEscapeConfig | None) -> dict:
    """The escape's keys of a leader evaluation's summary: ``escape`` and the fields of its trigger (``None`` for the
    other trigger's and, with ``cfg = None``, no escape, for all)."""
    on = cfg is not None
    return {"escape": on, "escape_zone": cfg.zone if on and cfg.trigger == "zone" else None,
            "escape_trigger": cfg.trigger if on else None,
            "escape_horizon": cfg.horizon if on and cfg.trigger == "predict" else None}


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
