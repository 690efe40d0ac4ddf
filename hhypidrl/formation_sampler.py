"""Seeded random formations (issue 21): training and held-out test formations from disjoint seeds.

Formation ``k`` of a split is drawn from its own generator, seeded ``SPLIT_SEEDS[split] + k``, so a formation does
not depend on how many others were drawn, and no training formation is ever a held-out one.
"""
from __future__ import annotations

import math

import torch

from .config import FollowerConfig, FormationConfig, RandomFormationConfig
from .formations import FormationError, validate_offsets

#: the first generator seed of each split; a split holds at most ``SPLIT_SIZE`` formations
SPLIT_SEEDS = {"train": 0, "held-out": 1 << 20}
SPLIT_SIZE = 1 << 20


def sample_offsets(n: int, cfg: RandomFormationConfig, generator: torch.Generator,
                   follower: FollowerConfig | None = None) -> torch.Tensor:
    """``n`` slots ``[n, 2]`` (float64, rounded to 1 mm) in the leader frame: each uniform in area over ``cfg``'s sector behind the leader,
    redrawn until it is ``min_separation`` from every earlier one (at most ``cfg.tries`` draws per slot), then checked
    like every user formation (:func:`~hhypidrl.formations.validate_offsets`)."""
    follower = follower or FollowerConfig()
    if cfg.min_distance < follower.collide_leader:
        raise FormationError(f"RandomFormationConfig.min_distance = {cfg.min_distance} m is inside the follower-leader "
                             f"collision distance FollowerConfig.collide_leader = {follower.collide_leader} m")
    if cfg.min_separation < 2 * follower.radius:
        raise FormationError(f"RandomFormationConfig.min_separation = {cfg.min_separation} m is below two follower "
                             f"radii (2 x FollowerConfig.radius = {2 * follower.radius} m)")
    d2 = (cfg.min_distance ** 2, cfg.max_distance ** 2)
    half = math.radians(cfg.max_bearing_deg)
    slots: list[torch.Tensor] = []
    for i in range(n):
        u = torch.rand(cfg.tries, 2, generator=generator, dtype=torch.float64)
        dist = torch.sqrt(d2[0] + u[:, 0] * (d2[1] - d2[0]))
        angle = math.pi + (2 * u[:, 1] - 1) * half
        cand = torch.stack((dist * torch.cos(angle), dist * torch.sin(angle)), -1)
        ok = torch.ones(cfg.tries, dtype=torch.bool)
        if slots:
            ok = (torch.cdist(cand, torch.stack(slots)) >= cfg.min_separation).all(-1)
        if not ok.any():
            raise FormationError(f"no room for slot {i + 1} of {n} after RandomFormationConfig.tries = {cfg.tries} "
                                 f"draws: {n} slots {cfg.min_separation} m apart do not fit between "
                                 f"{cfg.min_distance} and {cfg.max_distance} m within {cfg.max_bearing_deg} deg of "
                                 "straight behind; lower n_max or min_separation, or widen the sector")
        slots.append(cand[int(ok.nonzero()[0])])
    r = torch.stack(slots).round(decimals=3)                     # mm: readable JSON, same slots everywhere
    validate_offsets(r, follower)
    return r


def random_formation(k: int, split: str = "held-out", cfg: RandomFormationConfig | None = None,
                     follower: FollowerConfig | None = None) -> FormationConfig:
    """Formation ``k`` of ``split`` (``train`` or ``held-out``): ``N`` uniform in ``[n_min, n_max]``, then
    :func:`sample_offsets`, from the generator seeded ``SPLIT_SEEDS[split] + k``."""
    if split not in SPLIT_SEEDS:
        raise ValueError(f"unknown split {split!r}; known: {sorted(SPLIT_SEEDS)}")
    if not 0 <= k < SPLIT_SIZE:
        raise ValueError(f"formation index k = {k} is outside [0, {SPLIT_SIZE}) (the split's seeds)")
    cfg = cfg or RandomFormationConfig()
    g = torch.Generator().manual_seed(SPLIT_SEEDS[split] + k)
    n = int(torch.randint(cfg.n_min, cfg.n_max + 1, (1,), generator=g))
    offsets = sample_offsets(n, cfg, g, follower)
    return FormationConfig(offsets=tuple((float(x), float(y)) for x, y in offsets.tolist()))


def random_formations(count: int, split: str = "held-out", cfg: RandomFormationConfig | None = None,
                      follower: FollowerConfig | None = None) -> list[FormationConfig]:
    """Formations ``0 … count − 1`` of ``split`` (:func:`random_formation`)."""
    return [random_formation(k, split, cfg, follower) for k in range(count)]


def formation_pool(n: int, size: int, split: str = "train", start: int = 0, cfg: RandomFormationConfig | None = None,
                   follower: FollowerConfig | None = None) -> torch.Tensor:
    """``size`` formations of exactly ``n`` followers as one tensor ``[size, n, 2]`` (float32): formations
    ``start … start + size − 1`` of ``split`` drawn with ``N`` fixed at ``n`` (``cfg``'s sector and spacing), for a
    formation env that gives each world its own (``FormationEnv(formation_pool=...)``)."""
    cfg = (cfg or RandomFormationConfig()).replace(n_min=n, n_max=n)
    return torch.stack([torch.tensor(random_formation(k, split, cfg, follower).offsets, dtype=torch.float32)
                        for k in range(start, start + size)])
