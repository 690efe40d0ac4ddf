"""Reward terms as pure batched tensor functions, one per paper equation.

Leader: paper eq. 5-9 (SPEC §2); followers: paper §IV-B (SPEC §7). Each term is returned
separately so environments can expose it under its own key for logging.
"""
from __future__ import annotations

import math

import torch

from .config import FollowerRewardConfig, LeaderConfig, LeaderRewardConfig


def leader_dist_reward(dist: torch.Tensor, cfg: LeaderRewardConfig) -> torch.Tensor:
    """Paper eq. 6: ``R_dist = 10 exp(-0.2 D)``."""
    return cfg.dist_scale * torch.exp(-cfg.dist_decay * dist)


def leader_align_reward(psi: torch.Tensor, cfg: LeaderRewardConfig) -> torch.Tensor:
    """Paper eq. 7: ``R_align = 8 max(0, (pi - |psi|) / pi)``."""
    return cfg.align_scale * torch.clamp((math.pi - psi.abs()) / math.pi, min=0.0)


def leader_speed_reward(v: torch.Tensor, cfg: LeaderRewardConfig, robot: LeaderConfig) -> torch.Tensor:
    """Paper eq. 8 with the open bands paying 0 (SPEC §2).

    ``0.5 v`` on ``[0.3 v_max, 0.8 v_max]``; ``-5`` on ``[0.1, 0.1 v_max]``; ``-50`` below ``0.1``.
    """
    vmax = robot.max_speed
    good = (v >= cfg.speed_band_low * vmax) & (v <= cfg.speed_band_high * vmax)
    slow = (v >= cfg.stop_speed) & (v <= cfg.slow_fraction * vmax)
    stop = v < cfg.stop_speed
    zero = torch.zeros_like(v)
    return torch.where(good, cfg.speed_gain * v,
                       torch.where(stop, zero + cfg.stop_penalty, torch.where(slow, zero + cfg.slow_penalty, zero)))


def leader_steer_reward(phi: torch.Tensor, phi_prev: torch.Tensor, cfg: LeaderRewardConfig) -> torch.Tensor:
    """Paper eq. 9 (symbol typo fixed, SPEC §2): ``R_steer = -1.0 |phi_t - phi_{t-1}|``."""
    return -cfg.steer_coef * (phi - phi_prev).abs()


def leader_potential(dist: torch.Tensor, psi: torch.Tensor, cfg: LeaderRewardConfig) -> torch.Tensor:
    """``Phi(s) = R_dist + R_align``, the potential of the shaped reward option."""
    return leader_dist_reward(dist, cfg) + leader_align_reward(psi, cfg)


def leader_reward_terms(*, dist: torch.Tensor, psi: torch.Tensor, v: torch.Tensor, phi: torch.Tensor,
                        phi_prev: torch.Tensor, dist_prev: torch.Tensor | None, psi_prev: torch.Tensor | None,
                        reached: torch.Tensor, out_of_bounds: torch.Tensor, cfg: LeaderRewardConfig,
                        robot: LeaderConfig) -> dict[str, torch.Tensor]:
    """All leader reward terms at the post-step state, tensors ``[B]``; their sum is the reward.

    In ``mode="potential"`` the ``dist`` and ``align`` entries hold the shaped terms
    ``gamma Phi_part(s') - Phi_part(s)`` with the potential zero at terminal states; only this mode
    reads ``dist_prev, psi_prev`` (``None`` is accepted in ``mode="paper"``).
    """
    terminal = reached | out_of_bounds
    if cfg.mode == "paper":
        r_dist, r_align = leader_dist_reward(dist, cfg), leader_align_reward(psi, cfg)
    else:
        if dist_prev is None or psi_prev is None:
            raise ValueError("leader_reward_terms in mode='potential' needs dist_prev and psi_prev")
        keep = (~terminal).to(dist.dtype)
        r_dist = cfg.gamma * keep * leader_dist_reward(dist, cfg) - leader_dist_reward(dist_prev, cfg)
        r_align = cfg.gamma * keep * leader_align_reward(psi, cfg) - leader_align_reward(psi_prev, cfg)
    zero = torch.zeros_like(dist)
    return {
        "dist": r_dist,
        "align": r_align,
        "speed": leader_speed_reward(v, cfg, robot),
        "steer": leader_steer_reward(phi, phi_prev, cfg),
        "time": zero + cfg.time_penalty,
        "reach": torch.where(reached, zero + cfg.reach_bonus, zero),
        "boundary": torch.where(out_of_bounds & ~reached, zero + cfg.boundary_penalty, zero),
    }


# Followers: paper §IV-B reward, SPEC §7. Tensors [B, N] unless noted.

def follower_pos_reward(e: torch.Tensor, cfg: FollowerRewardConfig) -> torch.Tensor:
    """``R_pos = 8 exp(-2 e)`` with ``e`` the position error [m]."""
    return cfg.pos_scale * torch.exp(-cfg.pos_decay * e)


def follower_spacing_reward(e_dist: torch.Tensor, cfg: FollowerRewardConfig) -> torch.Tensor:
    """``R_spacing = 4 exp(-3 e_dist)`` with ``e_dist`` the follower's mean spacing error [m]."""
    return cfg.spacing_scale * torch.exp(-cfg.spacing_decay * e_dist)


def follower_holding_reward(e: torch.Tensor, cfg: FollowerRewardConfig) -> torch.Tensor:
    """``R_holding = 6 exp(-10 e^2)`` if ``e < 0.3`` else ``0``."""
    r = cfg.holding_scale * torch.exp(-cfg.holding_decay * e ** 2)
    return torch.where(e < cfg.holding_radius, r, torch.zeros_like(r))


def follower_progress_reward(e: torch.Tensor, e_prev: torch.Tensor, cfg: FollowerRewardConfig) -> torch.Tensor:
    """``R_progress = 3 max(0, e_{t-1} - e_t)``."""
    return cfg.progress_scale * torch.clamp(e_prev - e, min=0.0)


def follower_proximity_penalty(d_leader: torch.Tensor, d_peers: torch.Tensor, cfg: FollowerRewardConfig) -> torch.Tensor:
    """Soft collision penalty ``R_iL + sum_{j != i} R_ij``.

    ``R_iL = -6 (1 - d_iL/1.8)^2`` for ``d_iL < 1.8``, ``R_ij = -6 (1 - d_ij/2.25)^2`` for
    ``d_ij < 2.25``. ``d_leader [B, N]``, ``d_peers [B, N, N]`` (the diagonal is ignored).
    """
    near_l = torch.clamp(1.0 - d_leader / cfg.safe_dist_leader, min=0.0)
    near_f = torch.clamp(1.0 - d_peers / cfg.safe_dist_follower, min=0.0)
    n = d_peers.shape[-1]
    near_f = near_f * (1.0 - torch.eye(n, dtype=near_f.dtype, device=near_f.device))
    return -cfg.proximity_scale * (near_l ** 2 + (near_f ** 2).sum(-1))


def follower_terminal_reward(e: torch.Tensor, collided: torch.Tensor, reached: torch.Tensor,
                             cfg: FollowerRewardConfig) -> torch.Tensor:
    """SPEC §7 ``R_terminal``: ``-100`` to all on a collision (``collided [B]``); ``+50`` to each
    follower with ``e < 0.5`` when the leader reaches its target (``reached [B]``) without one."""
    zero = torch.zeros_like(e)
    bonus = torch.where((reached & ~collided).unsqueeze(-1) & (e < cfg.arrival_radius), zero + cfg.arrival_bonus, zero)
    return torch.where(collided.unsqueeze(-1), zero + cfg.collision_penalty, bonus)


def follower_reward_terms(*, e: torch.Tensor, e_prev: torch.Tensor, e_dist: torch.Tensor, d_leader: torch.Tensor,
                          d_peers: torch.Tensor, collided: torch.Tensor, reached: torch.Tensor,
                          cfg: FollowerRewardConfig) -> dict[str, torch.Tensor]:
    """All follower reward terms ``[B, N]`` at the post-step state; their sum is the reward."""
    return {
        "pos": follower_pos_reward(e, cfg),
        "spacing": follower_spacing_reward(e_dist, cfg),
        "holding": follower_holding_reward(e, cfg),
        "progress": follower_progress_reward(e, e_prev, cfg),
        "proximity": follower_proximity_penalty(d_leader, d_peers, cfg),
        "terminal": follower_terminal_reward(e, collided, reached, cfg),
    }
