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


def leader_target(raw: torch.Tensor) -> torch.Tensor:
    """The target ``[..., 2]`` of raw leader observations ``raw [..., 8]`` (:func:`leader_raw_observation`): the
    position plus the offset ``(dx, dy)`` to it."""
    return raw[..., 0:2] + raw[..., 4:6]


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


GENERAL_FOLLOWER_OBS_NAMES = ("slot_x", "slot_y", "e_x", "e_y", "dv_x", "dv_y", "leader_v", "leader_omega",
                              "peers_mean_x", "peers_mean_y", "peers_max")


def general_follower_observation(error: torch.Tensor, rel_velocity: torch.Tensor, leader_state: torch.Tensor,
                                 offsets: torch.Tensor, r_norm: float, v_max: float, omega_norm: float
                                 ) -> torch.Tensor:
    """The formation-general follower observation ``[B, N, 11]`` (issue 21; SPEC §12, last bullet), all in the
    leader frame ``O_L``, in the order of :data:`GENERAL_FOLLOWER_OBS_NAMES`:

    - the follower's own slot ``r_i / r_norm``, its error ``e_i / r_norm`` and its velocity error against the slot's,
      ``(u_i - omega (-r_y, r_x)) / v_f,max`` (``u_i`` its velocity relative to the leader's, ``omega (-r_y, r_x)``
      the slot's);
    - the leader's ``v / v_f,max`` and ``omega / omega_norm``;
    - the peers, pooled: a peer ``j``'s error relative to its desired relative position is
      ``(p_j - p_i) - (d_j - d_i) = e_i - e_j``; the mean of those over the peers (2 values: where the formation as a
      whole sits relative to this follower's error) and the largest norm (1: the peer most out of place, the one a
      collision would come from), each ``/ r_norm``. Mean and max are symmetric in the peers, so the pooled part
      does not depend on their order, and have the same meaning for any ``N`` (zeros for ``N = 1``).

    ``error``, ``rel_velocity [B, N, 2]``, ``leader_state [B, N, 4]`` (``[v, omega, ...]``), ``offsets [N, 2]`` (or
    ``[B, N, 2]``, a formation per world)."""
    b, n, _ = error.shape
    r = offsets.to(error).expand(b, n, 2)
    v, omega = leader_state[..., :1], leader_state[..., 1:2]
    slot_vel = torch.cat((-omega * r[..., 1:], omega * r[..., :1]), -1)      # relative to the leader's velocity
    rel = error.unsqueeze(-2) - error.unsqueeze(-3)                  # [B, i, j, 2] = e_i - e_j
    if n > 1:
        mean = rel.sum(-2) / (n - 1)                                  # the j = i term is zero
        worst = rel.norm(dim=-1).max(-1, keepdim=True).values
    else:
        mean, worst = torch.zeros_like(error), torch.zeros_like(error[..., :1])
    return torch.cat((r / r_norm, error / r_norm, (rel_velocity - slot_vel) / v_max, v / v_max, omega / omega_norm,
                      mean / r_norm, worst / r_norm), -1)
