"""Random initial conditions (SPEC §2), drawn with an explicit generator for reproducibility."""
from __future__ import annotations

from typing import Callable

import torch

from .config import LeaderConfig, WorldConfig
from .geometry import wrap_angle

MAX_ROUNDS = 10_000
"""Rejection rounds before giving up; configs are checked to accept >= 1 % of draws, so a world is left
unfinished after this many rounds with probability below 0.99 ** 10 000 ~ 1e-44."""

EDGE_NORMALS = torch.tensor([torch.pi, 0.0, -torch.pi / 2, torch.pi / 2])
"""Outward normal headings of the region's left, right, bottom and top edges."""


def nearest_edge(x: torch.Tensor, y: torch.Tensor, width: float, height: float, margin: float = 0.0
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance ``[...]`` to the nearest edge of ``[margin, width - margin] x [margin, height - margin]`` and which
    edge it is (an index into :data:`EDGE_NORMALS`: left, right, bottom, top)."""
    near, side = torch.stack((x - margin, width - margin - x, y - margin, height - margin - y), -1).min(-1)
    return near, side


def _rejection(n: int, draw: Callable[[int], tuple[torch.Tensor, ...]], what: str) -> list[torch.Tensor]:
    """``n`` accepted rows of ``draw(k)``, which returns ``k`` candidate rows of each value and, last, the accept
    mask ``[k]``: vectorised rejection sampling, redrawing only the rows still missing, at most ``MAX_ROUNDS``
    rounds (then a ``RuntimeError`` saying ``what`` could not be drawn)."""
    out, todo = None, torch.arange(n)
    for _ in range(MAX_ROUNDS):
        if not todo.numel():
            break
        *values, ok = draw(todo.numel())
        if out is None:
            out = [torch.empty(n, *v.shape[1:]) for v in values]
        for o, v in zip(out, values):
            o[todo[ok]] = v[ok]
        todo = todo[~ok]
    if todo.numel():
        raise RuntimeError(f"no {what} in {MAX_ROUNDS} rounds of draws")
    return out


def _spawn_box(world: WorldConfig, robot: LeaderConfig) -> tuple[torch.Tensor, torch.Tensor]:
    m = robot.spawn_margin
    return torch.tensor([m, m]), torch.tensor([world.width - 2 * m, world.height - 2 * m])


def sample_start_and_target(n: int, world: WorldConfig, robot: LeaderConfig, generator: torch.Generator,
                            device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Start ``[n, 2]``, target ``[n, 2]`` uniform in the spawn square, at least the minimum distance
    apart (rejection sampling, vectorised, at most ``MAX_ROUNDS`` rounds), and heading ``[n]`` uniform in ``[-pi, pi)``.
    With ``robot.edge_start_share`` a share of them is then redrawn edge-facing (:func:`edge_facing_starts`).

    Draws happen on the CPU generator and are moved to ``device``, so a seed gives the same worlds
    on every device.
    """
    lo, span = _spawn_box(world, robot)

    def draw(k):
        s = lo + span * torch.rand(k, 2, generator=generator)
        t = lo + span * torch.rand(k, 2, generator=generator)
        return s, t, (s - t).norm(dim=-1) >= robot.min_start_target_dist

    start, target = _rejection(n, draw, f"start/target pair at least LeaderConfig.min_start_target_dist = "
                                        f"{robot.min_start_target_dist} m apart")
    heading = (torch.rand(n, generator=generator) * 2 - 1) * torch.pi
    if robot.edge_start_share > 0:                # drawn after the uniform ones: a share of 0 leaves every draw as is
        rows = (torch.rand(n, generator=generator) < robot.edge_start_share).nonzero().view(-1)
        if rows.numel():
            start[rows], target[rows], heading[rows] = edge_facing_starts(rows.numel(), world, robot, generator)
    return start.to(device), target.to(device), heading.to(device)


def edge_facing_starts(n: int, world: WorldConfig, robot: LeaderConfig,
                       generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` edge-facing starts (the hard case of a leader that cannot turn on the spot): the start uniform in the
    spawn area within ``robot.edge_start_band`` of its border, the heading the nearest edge's outward normal
    ``+- robot.edge_start_cone``, the target uniform in the spawn area, ``min_start_target_dist`` away and behind
    (``(target - start) . (cos h, sin h) < 0``); rejection sampling on the CPU generator like
    :func:`sample_start_and_target`."""
    lo, span = _spawn_box(world, robot)
    m, w, h = robot.spawn_margin, world.width, world.height

    def draw(k):
        s = lo + span * torch.rand(k, 2, generator=generator)
        t = lo + span * torch.rand(k, 2, generator=generator)
        near, side = nearest_edge(s[:, 0], s[:, 1], w, h, m)
        hd = EDGE_NORMALS[side] + (torch.rand(k, generator=generator) * 2 - 1) * robot.edge_start_cone
        rel = t - s
        behind = rel[:, 0] * torch.cos(hd) + rel[:, 1] * torch.sin(hd) < 0
        return s, t, hd, (near <= robot.edge_start_band) & (rel.norm(dim=-1) >= robot.min_start_target_dist) & behind

    start, target, heading = _rejection(n, draw, f"edge-facing start (LeaderConfig.edge_start_band = "
                                                 f"{robot.edge_start_band} m) with a target behind it at least "
                                                 f"min_start_target_dist = {robot.min_start_target_dist} m away")
    return start, target, wrap_angle(heading)
