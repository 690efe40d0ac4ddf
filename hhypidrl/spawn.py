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
    return start.to(device), target.to(device), heading.to(device)
