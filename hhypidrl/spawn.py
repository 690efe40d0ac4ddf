"""Random initial conditions (SPEC §2), drawn with an explicit generator for reproducibility."""
from __future__ import annotations

import torch

from .config import LeaderConfig, WorldConfig

MAX_ROUNDS = 10_000
"""Rejection rounds before giving up; configs are checked to accept >= 1 % of draws, so a world is left
unfinished after this many rounds with probability below 0.99 ** 10 000 ~ 1e-44."""


def sample_start_and_target(n: int, world: WorldConfig, robot: LeaderConfig, generator: torch.Generator,
                            device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Start ``[n, 2]``, target ``[n, 2]`` uniform in the spawn square, at least the minimum distance
    apart (rejection sampling, vectorised, at most ``MAX_ROUNDS`` rounds), and heading ``[n]`` uniform in ``[-pi, pi)``.

    Draws happen on the CPU generator and are moved to ``device``, so a seed gives the same worlds
    on every device.
    """
    m = robot.spawn_margin
    lo = torch.tensor([m, m])
    span = torch.tensor([world.width - 2 * m, world.height - 2 * m])
    start = torch.empty(n, 2)
    target = torch.empty(n, 2)
    todo = torch.arange(n)
    for _ in range(MAX_ROUNDS):
        if not todo.numel():
            break
        k = todo.numel()
        s = lo + span * torch.rand(k, 2, generator=generator)
        t = lo + span * torch.rand(k, 2, generator=generator)
        ok = (s - t).norm(dim=-1) >= robot.min_start_target_dist
        start[todo[ok]], target[todo[ok]] = s[ok], t[ok]
        todo = todo[~ok]
    if todo.numel():
        raise RuntimeError(f"no start/target pair at least LeaderConfig.min_start_target_dist = "
                           f"{robot.min_start_target_dist} m apart in {MAX_ROUNDS} rounds of draws")
    heading = (torch.rand(n, generator=generator) * 2 - 1) * torch.pi
    if robot.edge_start_share > 0:                # drawn after the uniform ones: a share of 0 leaves every draw as is
        rows = (torch.rand(n, generator=generator) < robot.edge_start_share).nonzero().view(-1)
        if rows.numel():
            start[rows], target[rows], heading[rows] = edge_facing_starts(rows.numel(), world, robot, generator)
    return start.to(device), target.to(device), heading.to(device)


EDGE_NORMALS = torch.tensor([torch.pi, 0.0, -torch.pi / 2, torch.pi / 2])
"""Outward normal headings of the region's left, right, bottom and top edges."""


def edge_facing_starts(n: int, world: WorldConfig, robot: LeaderConfig,
                       generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` edge-facing starts (the hard case of a leader that cannot turn on the spot): the start uniform in the
    spawn area within ``robot.edge_start_band`` of its border, the heading the nearest edge's outward normal
    ``+- robot.edge_start_cone``, the target uniform in the spawn area, ``min_start_target_dist`` away and behind
    (``(target - start) . (cos h, sin h) < 0``); rejection sampling on the CPU generator like
    :func:`sample_start_and_target`."""
    m, w, h = robot.spawn_margin, world.width, world.height
    lo = torch.tensor([m, m])
    span = torch.tensor([w - 2 * m, h - 2 * m])
    start, target, heading = torch.empty(n, 2), torch.empty(n, 2), torch.empty(n)
    todo = torch.arange(n)
    for _ in range(MAX_ROUNDS):
        if not todo.numel():
            break
        k = todo.numel()
        s = lo + span * torch.rand(k, 2, generator=generator)
        t = lo + span * torch.rand(k, 2, generator=generator)
        gap = torch.stack((s[:, 0] - m, w - m - s[:, 0], s[:, 1] - m, h - m - s[:, 1]), -1)
        near, side = gap.min(-1)
        hd = EDGE_NORMALS[side] + (torch.rand(k, generator=generator) * 2 - 1) * robot.edge_start_cone
        rel = t - s
        behind = rel[:, 0] * torch.cos(hd) + rel[:, 1] * torch.sin(hd) < 0
        ok = (near <= robot.edge_start_band) & (rel.norm(dim=-1) >= robot.min_start_target_dist) & behind
        start[todo[ok]], target[todo[ok]], heading[todo[ok]] = s[ok], t[ok], hd[ok]
        todo = todo[~ok]
    if todo.numel():
        raise RuntimeError(f"no edge-facing start (LeaderConfig.edge_start_band = {robot.edge_start_band} m) with a "
                           f"target behind it at least min_start_target_dist = {robot.min_start_target_dist} m away "
                           f"in {MAX_ROUNDS} rounds of draws")
    return start, target, torch.remainder(heading + torch.pi, 2 * torch.pi) - torch.pi
