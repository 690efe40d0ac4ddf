"""Formation metrics as pure batched tensor functions (SPEC §8, paper eq. 35).

The per-step formation-wide errors here are the same computation the observation transform
:class:`hhypidrl.transforms.FormationErrorFeature` and the evaluation use.
"""
from __future__ import annotations

import math

import torch

from .formations import pairwise_distances
from .stats import mean_ci, proportion_ci


def position_errors(p_follower: torch.Tensor, p_desired: torch.Tensor) -> torch.Tensor:
    """``e_i = ||P_i - P_i,d||`` in ``O_W``: ``[..., N, 2]`` -> ``[..., N]``."""
    return (p_follower - p_desired).norm(dim=-1)


def spacing_errors(p_follower: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``(1/(N-1)) sum_{j != i} | ||P_i - P_j|| - ||r_i - r_j|| |`` (SPEC §8): ``[..., N, 2]`` -> ``[..., N]``.

    ``offsets [N, 2]`` give the desired distances; zero for a single follower.
    """
    r = offsets.to(p_follower)
    return spacing_errors_from_distances(pairwise_distances(p_follower), pairwise_distances(r))


def spacing_errors_from_distances(d: torch.Tensor, d_star: torch.Tensor) -> torch.Tensor:
    """:func:`spacing_errors` from the pairwise distances ``d [..., N, N]`` and desired ones ``d_star [N, N]``."""
    n = d.shape[-1]
    if n == 1:
        return torch.zeros(d.shape[:-1], dtype=d.dtype, device=d.device)
    return (d - d_star).abs().sum(-1) / (n - 1)


def formation_mean_errors(pos_err: torch.Tensor, spacing_err: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Formation-wide mean over followers of ``pos_err, spacing_err [..., N]`` -> two ``[...]``."""
    return pos_err.mean(-1), spacing_err.mean(-1)


def episode_metrics(mean_pos_err: torch.Tensor, mean_spacing_err: torch.Tensor, valid: torch.Tensor,
                    reached: torch.Tensor, collided: torch.Tensor, window: float = 0.3,
                    threshold: float = 0.5) -> dict[str, torch.Tensor]:
    """Per-episode AvgPosErr, AvgDistErr and the success flag of SPEC §8.

    ``mean_pos_err, mean_spacing_err [E, T]``: formation-mean errors after each step; ``valid [E, T]``
    marks the steps of each episode (a prefix of length ``T_k``); ``reached, collided [E]`` bool.
    Success: the leader reached its target, no collision, and over the last ``ceil(window T_k)``
    steps both mean errors are below ``threshold``. Returns ``avg_pos_err, avg_dist_err, success,
    steps`` (each ``[E]``).
    """
    w = valid.to(mean_pos_err.dtype)
    steps = w.sum(-1)
    avg_pos = (mean_pos_err * w).sum(-1) / steps.clamp_min(1)
    avg_dist = (mean_spacing_err * w).sum(-1) / steps.clamp_min(1)
    idx = torch.arange(valid.shape[-1], device=valid.device)
    n_tail = torch.ceil(window * steps - 1e-9).clamp_min(1)
    tail = w * (idx >= (steps - n_tail).unsqueeze(-1)).to(w.dtype)
    tail_pos = (mean_pos_err * tail).sum(-1) / tail.sum(-1).clamp_min(1)
    tail_dist = (mean_spacing_err * tail).sum(-1) / tail.sum(-1).clamp_min(1)
    success = reached & ~collided & (tail_pos < threshold) & (tail_dist < threshold)
    return {"avg_pos_err": avg_pos, "avg_dist_err": avg_dist, "success": success, "steps": steps}


SMOOTHNESS_KEYS = ("accel_mean", "accel_p95", "accel_max", "jerk_mean", "jerk_p95", "jerk_max")


def smoothness_samples(velocity: torch.Tensor, valid: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The followers' realised acceleration and jerk magnitudes, one sample per follower and step (issue 19).

    ``velocity [E, T+1, N, 2]``: each follower's velocity at reset (index 0, at rest) and after each step;
    ``valid [E, T]`` marks the steps of each episode (a prefix). Acceleration of step ``t``:
    ``|v_t - v_{t-1}| / dt`` (every valid step, the first from rest included); jerk: ``|a_t - a_{t-1}| / dt`` with
    ``a_t = (v_t - v_{t-1}) / dt`` (valid steps from the second on). Returns two 1-d tensors [m/s^2], [m/s^3].
    """
    acc = (velocity[:, 1:] - velocity[:, :-1]) / dt                            # [E, T, N, 2]
    jerk = (acc[:, 1:] - acc[:, :-1]) / dt                                     # [E, T-1, N, 2]
    n = velocity.shape[2]
    acc_mask = valid.unsqueeze(-1).expand(-1, -1, n)
    jerk_mask = (valid[:, 1:] & valid[:, :-1]).unsqueeze(-1).expand(-1, -1, n)
    return acc.norm(dim=-1)[acc_mask], jerk.norm(dim=-1)[jerk_mask]


def smoothness_summary(accel: torch.Tensor, jerk: torch.Tensor) -> dict[str, float]:
    """Mean, 95th percentile and maximum of pooled :func:`smoothness_samples` (``SMOOTHNESS_KEYS``)."""
    out = {}
    for name, x in (("accel", accel.double()), ("jerk", jerk.double())):
        empty = x.numel() == 0
        out[f"{name}_mean"] = 0.0 if empty else float(x.mean())
        out[f"{name}_p95"] = 0.0 if empty else float(torch.quantile(x, 0.95))
        out[f"{name}_max"] = 0.0 if empty else float(x.max())
    return out


def summarize(per_episode: dict[str, torch.Tensor]) -> dict[str, float]:
    """Means with 95 % intervals over episodes (paper eq. 35: mean over followers, steps, episodes)."""
    e = int(per_episode["success"].numel())
    out: dict[str, float] = {"episodes": e}
    for key in ("avg_pos_err", "avg_dist_err", "steps"):
        m, h = mean_ci(per_episode[key])
        out[key], out[key + "_ci95"] = m, (0.0 if math.isnan(h) else h)
    rate, lo, hi = proportion_ci(int(per_episode["success"].sum()), e)
    out.update(success_rate=rate, success_rate_ci95_low=lo, success_rate_ci95_high=hi)
    for key in ("reached", "collided"):
        if key in per_episode:
            out[key + "_rate"] = float(per_episode[key].float().mean())
    return out
