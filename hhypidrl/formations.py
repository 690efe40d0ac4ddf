"""Formation slots ``(X_i, Y_i)`` in the leader frame ``O_L`` (x forward, y left), SPEC §4.

Named patterns scale with ``spacing`` (2 m by default, which gives the paper's triangle and line
exactly); any user list of ``N >= 1`` offsets is accepted once it passes :func:`validate_offsets`.
"""
from __future__ import annotations

import math

import torch

from .config import ConfigError, FollowerConfig, FormationConfig
from .geometry import rotate


class FormationError(ConfigError):
    """A formation is malformed or puts robots inside each other."""


def named_offsets(name: str, spacing: float = 2.0) -> list[tuple[float, float]]:
    """The slots of a named formation as ``[(X, Y), ...]`` with length scale ``s = spacing``.

    - ``triangle`` (paper): ``(-s, 0)``, then ``s`` behind it at +-60 deg: ``(-1.5 s, +-s sqrt(3)/2)``.
    - ``line`` (paper, "vertical line"): ``(-s, 0), (-2 s, 0), (-3 s, 0)``.
    - ``square``: side ``s``, ``(-s, +-s/2), (-2 s, +-s/2)``.
    - ``rectangle``: ``s`` long, ``2 s`` wide, ``(-s, +-s), (-2 s, +-s)``.
    - ``v`` / ``wedge``: two arms at 45 deg behind the leader, ``(-k s / sqrt2, +-k s / sqrt2)``, k = 1, 2.
    - ``diamond``: the leader at the front tip, ``(-s, +-s), (-2 s, 0)``.
    """
    s, h = spacing, math.sqrt(3.0) / 2
    a = spacing / math.sqrt(2.0)
    table = {
        "triangle": [(-s, 0.0), (-1.5 * s, h * s), (-1.5 * s, -h * s)],
        "line": [(-s, 0.0), (-2 * s, 0.0), (-3 * s, 0.0)],
        "square": [(-s, s / 2), (-s, -s / 2), (-2 * s, s / 2), (-2 * s, -s / 2)],
        "rectangle": [(-s, s), (-s, -s), (-2 * s, s), (-2 * s, -s)],
        "v": [(-a, a), (-a, -a), (-2 * a, 2 * a), (-2 * a, -2 * a)],
        "diamond": [(-s, s), (-s, -s), (-2 * s, 0.0)],
    }
    table["wedge"] = table["v"]
    if name not in table:
        raise FormationError(f"unknown formation {name!r}; known: {sorted(table)}")
    return table[name]


def validate_offsets(offsets, follower: FollowerConfig | None = None) -> torch.Tensor:
    """Check and return offsets as a float tensor ``[N, 2]``.

    Rejects a wrong shape, ``N = 0``, non-finite values, two slots closer than two follower radii,
    and a slot inside the follower-leader collision distance of the leader.
    """
    follower = follower or FollowerConfig()
    try:
        r = torch.as_tensor(offsets, dtype=torch.float32)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"formation offsets must be a list of (X, Y) pairs: {exc}") from None
    if r.ndim != 2 or r.shape[-1] != 2 or r.shape[0] < 1:
        raise FormationError(f"formation offsets must have shape [N >= 1, 2], got {list(r.shape)}")
    if not torch.isfinite(r).all():
        raise FormationError(f"formation offsets must be finite, got {r.tolist()}")
    to_leader = r.norm(dim=-1)
    bad = (to_leader < follower.collide_leader).nonzero().view(-1)
    if bad.numel():
        i = int(bad[0])
        raise FormationError(f"formation slot {i} {r[i].tolist()} is {float(to_leader[i]):.3f} m from the leader, "
                             f"inside the follower-leader collision distance FollowerConfig.collide_leader = "
                             f"{follower.collide_leader} m")
    gap = pairwise_distances(r) + torch.eye(r.shape[0]) * 1e9
    min_sep = 2 * follower.radius
    if (gap < min_sep).any():
        i, j = (gap < min_sep).nonzero()[0].tolist()
        raise FormationError(f"formation slots {i} and {j} are {float(gap[i, j]):.3f} m apart, closer than two "
                             f"follower radii (2 x FollowerConfig.radius = {min_sep} m)")
    return r


def formation_offsets(formation: FormationConfig | None = None,
                      follower: FollowerConfig | None = None) -> torch.Tensor:
    """The validated slots ``[N, 2]`` of a formation config (explicit ``offsets`` win over ``name``)."""
    return validate_offsets((formation or FormationConfig()).slots(), follower)


def desired_positions(leader_pos: torch.Tensor, leader_theta: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Desired follower positions ``p_d = p_L + R(theta) r`` in ``O_W``.

    ``leader_pos [B, 2]``, ``leader_theta [B]``, ``offsets [N, 2]`` -> ``[B, N, 2]``.
    """
    return leader_pos.unsqueeze(-2) + rotate(offsets.to(leader_pos), leader_theta.unsqueeze(-1))


def sample_follower_positions(p_desired: torch.Tensor, leader_pos: torch.Tensor, follower: FollowerConfig,
                              generator: torch.Generator, tries: int = 100) -> torch.Tensor:
    """SPEC §4 spawn: each follower at its slot plus a uniform point in a disc of radius
    ``spawn_radius``; worlds with a follower-follower or follower-leader collision are redrawn.

    ``p_desired [B, N, 2]``, ``leader_pos [B, 2]`` -> ``[B, N, 2]``. Draws use the CPU generator.
    Raises ``FormationError`` if some world is still colliding after ``tries`` rounds.
    """
    b, n, _ = p_desired.shape
    slots, lead = p_desired.cpu(), leader_pos.cpu()
    out = slots.clone()
    todo = torch.arange(b)
    for _ in range(tries):
        if todo.numel() == 0:
            return out.to(p_desired)
        u = torch.rand(todo.numel(), n, 2, generator=generator)
        radius = follower.spawn_radius * u[..., 0].sqrt()
        angle = 2 * math.pi * u[..., 1]
        p = slots[todo] + torch.stack((radius * torch.cos(angle), radius * torch.sin(angle)), -1)
        bad = collisions(p, lead[todo], follower)
        out[todo[~bad]] = p[~bad]
        todo = todo[bad]
    if todo.numel():
        raise FormationError(f"could not spawn followers without collision in {tries} tries "
                             f"(spawn_radius = {follower.spawn_radius} m)")
    return out.to(p_desired)


def pairwise_distances(p: torch.Tensor) -> torch.Tensor:
    """Follower-follower centre distances ``[..., N, 2]`` -> ``[..., N, N]``."""
    return (p.unsqueeze(-2) - p.unsqueeze(-3)).norm(dim=-1)


def collisions(p_follower: torch.Tensor, leader_pos: torch.Tensor, follower: FollowerConfig) -> torch.Tensor:
    """SPEC §3 collision flag per world ``[B]``: a follower pair closer than ``collide_follower`` or
    a follower closer than ``collide_leader`` to the leader. ``[B, N, 2]``, ``[B, 2]``."""
    return collisions_from_distances(pairwise_distances(p_follower), leader_distances(p_follower, leader_pos), follower)


def leader_distances(p_follower: torch.Tensor, leader_pos: torch.Tensor) -> torch.Tensor:
    """Follower-leader centre distances ``[B, N]`` from ``[B, N, 2]``, ``[B, 2]``."""
    return (p_follower - leader_pos.unsqueeze(-2)).norm(dim=-1)


def collisions_from_distances(d_ff: torch.Tensor, d_fl: torch.Tensor, follower: FollowerConfig) -> torch.Tensor:
    """:func:`collisions` from precomputed distances ``d_ff [B, N, N]`` (diagonal ignored), ``d_fl [B, N]``."""
    n = d_ff.shape[-1]
    off_diag = ~torch.eye(n, dtype=torch.bool, device=d_ff.device)
    return ((d_ff < follower.collide_follower) & off_diag).flatten(-2).any(-1) | (d_fl < follower.collide_leader).any(-1)
