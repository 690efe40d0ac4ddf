"""Reward terms as pure batched tensor functions, one per paper equation.

Leader: paper eq. 5-9 (SPEC §2). Each term is returned separately so environments can expose it
under its own key for logging.
"""
from __future__ import annotations

import math

import torch

from .config import LeaderConfig, LeaderRewardConfig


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
                        phi_prev: torch.Tensor, dist_prev: torch.Tensor, psi_prev: torch.Tensor,
                        reached: torch.Tensor, out_of_bounds: torch.Tensor, cfg: LeaderRewardConfig,
                        robot: LeaderConfig) -> dict[str, torch.Tensor]:
    """All leader reward terms at the post-step state, tensors ``[B]``; their sum is the reward.

    In ``mode="potential"`` the ``dist`` and ``align`` entries hold the shaped terms
    ``gamma Phi_part(s') - Phi_part(s)`` with the potential zero at terminal states.
    """
    terminal = reached | out_of_bounds
    if cfg.mode == "paper":
        r_dist, r_align = leader_dist_reward(dist, cfg), leader_align_reward(psi, cfg)
    else:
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
