"""Observation features as pure batched tensor functions (SPEC §2, §6)."""
from __future__ import annotations

import math

import torch

from .config import LeaderConfig, WorldConfig
from .geometry import wrap_angle

LEADER_OBS_NAMES = ("x", "y", "theta", "v", "dx", "dy", "D", "psi")


def leader_raw_observation(x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor, v: torch.Tensor,
                           target: torch.Tensor) -> torch.Tensor:
    """The paper's 8 raw leader values ``[x, y, theta, v, dx, dy, D, psi]`` -> ``[B, 8]``.

    ``x, y, theta, v`` are ``[B]``, ``target`` is ``[B, 2]``; ``psi = wrap(atan2(dy, dx) - theta)``.
    """
    dx, dy = target[..., 0] - x, target[..., 1] - y
    dist = torch.hypot(dx, dy)
    psi = wrap_angle(torch.atan2(dy, dx) - theta)
    return torch.stack((x, y, theta, v, dx, dy, dist, psi), dim=-1)


def leader_obs_scale(world: WorldConfig, robot: LeaderConfig) -> torch.Tensor:
    """Per-feature divisors of the paper's normalisation (``2W - 1`` is the paper's choice) ``[8]``."""
    w, h = world.width, world.height
    return torch.tensor([2 * w - 1, 2 * h - 1, math.pi, robot.max_speed, w, h, math.hypot(w, h), math.pi])


def normalize_leader_observation(obs: torch.Tensor, world: WorldConfig, robot: LeaderConfig) -> torch.Tensor:
    """Paper §IV-A normalisation of ``[..., 8]`` raw leader observations."""
    return obs / leader_obs_scale(world, robot).to(obs)


def leader_obs_dim(feasibility=None) -> int:
    """Length of the leader observation: the paper's 8 values, plus what a ``FeasibilityConfig`` appends
    (:attr:`~hhypidrl.config.FeasibilityConfig.n_features`: 3 limit features, 7 with the acceleration limit)."""
    return len(LEADER_OBS_NAMES) + (0 if feasibility is None else feasibility.n_features)


def follower_obs_dim(n_followers: int) -> int:
    """Length of the SPEC §6 follower observation: ``12 + 4 (N - 1)`` (20 for N = 3)."""
    return 12 + 4 * (n_followers - 1)
