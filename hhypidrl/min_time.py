"""The leader's minimum time to its target under a follower acceleration limit, walls aside (issue 19).

The line-of-sight relaxation (:mod:`hhypidrl.leader_relaxation`) drops the lateral offset, and so cannot steer a
leader: its value never asks it to face the target. This keeps the whole problem but the walls. The state is a
:class:`~hhypidrl.leader_relaxation.MoveGrid` state ``(v, phi)`` and the target in the leader's frame, at distance
``D`` and bearing ``beta``. A move to ``(v', phi')`` carries the target, in the env's Euler step, to

    (D cos beta - v' dt, D sin beta) rotated by -omega' dt,        omega' = v' tan(phi') / L_d,

which depends on the move alone, not on where it starts. The steps left obey

    V(s, D, beta) = 0 where D < r,   else  1 + min over feasible moves (s -> s') of V(s', D', beta'),

solved by value iteration from ``V = 0`` on a grid: ``bearing_bins`` over ``[-pi, pi)`` and ``dist_bins`` uniform
in ``sqrt(D)`` from ``sqrt(r)`` to ``sqrt(max_dist)`` (finer near the target), interpolated bilinearly
(semi-Lagrangian). Only the states reachable from rest under the limit are kept. Interpolation makes ``V`` an
approximation, neither a bound nor a certificate; what it is for is :class:`~hhypidrl.agents.min_time_leader.
MinTimeLeader`, which drives by it in the real env, where its steps are measured, not estimated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .config import LeaderConfig, WorldConfig
from .formations import formation_offsets
from .leader_relaxation import MoveGrid, SlotLimit, design_limit, move_grid


TRAPPED = 1e4         # V of a state with no feasible move at all (only without the hold bound): finite, so never picked


@dataclass(frozen=True)
class MinTimeTable:
    """``value [R, bearing_bins, dist_bins]`` (float32, steps) for the ``R`` grid states reachable from rest
    (``states [R]``; ``row_of [S]`` is each grid state's row, ``-1`` if unreachable), over the :class:`MoveGrid`
    ``grid`` it was solved on, with the value iteration's count and last largest change."""

    value: torch.Tensor
    states: torch.Tensor
    row_of: torch.Tensor
    grid: MoveGrid
    target_radius: float
    max_dist: float
    dt: float
    iterations: int
    residual: float

    def lookup(self, rows: torch.Tensor, dist: torch.Tensor, bearing: torch.Tensor) -> torch.Tensor:
        """``V`` at rows (of ``value``) and targets ``dist, bearing`` (all broadcast); ``0`` inside the target
        radius."""
        return _interpolate(self.value, rows, dist, bearing, self.target_radius, self.max_dist)


def reachable_states(grid: MoveGrid) -> torch.Tensor:
    """``[S]`` bool: the grid states some chain of feasible moves reaches from rest."""
    seen = torch.zeros(grid.successor.shape[0], dtype=torch.bool)
    seen[grid.rest] = True
    frontier = seen.clone()
    while frontier.any():
        nxt = torch.zeros_like(seen)
        nxt[grid.successor[frontier][grid.feasible[frontier]]] = True
        frontier = nxt & ~seen
        seen |= nxt
    return seen


def target_after_move(dist: torch.Tensor, bearing: torch.Tensor, new_speed: torch.Tensor, turn: torch.Tensor,
                      dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The target's distance and bearing in the leader's frame after a step at ``new_speed`` that turns by
    ``turn`` (``omega' dt``) [rad], from ``dist, bearing`` before it (all broadcast)."""
    x, y = dist * torch.cos(bearing) - new_speed * dt, dist * torch.sin(bearing)
    c, s = torch.cos(turn), torch.sin(turn)
    x, y = c * x + s * y, -s * x + c * y
    return torch.hypot(x, y), torch.atan2(y, x)


def _interpolate(value: torch.Tensor, rows: torch.Tensor, dist: torch.Tensor, bearing: torch.Tensor, radius: float,
                 max_dist: float) -> torch.Tensor:
    """Bilinear ``value [R, nb, nd]`` of rows ``rows`` at ``dist, bearing`` (all broadcast; bearing periodic,
    ``sqrt(D)`` clamped to the grid); ``0`` where ``dist < radius``."""
    _, nb, nd = value.shape
    u0, u1 = math.sqrt(radius), math.sqrt(max_dist)
    fb = (bearing + math.pi) * (nb / (2 * math.pi))
    fd = ((dist.clamp(radius, max_dist).sqrt() - u0) * ((nd - 1) / (u1 - u0))).clamp(0.0, nd - 1 - 1e-4)
    b0, d0 = torch.floor(fb), torch.floor(fd)
    wb, wd = (fb - b0).to(value.dtype), (fd - d0).to(value.dtype)
    base = rows * (nb * nd) + d0.long()
    b0 = b0.long() % nb
    flat = value.reshape(-1)
    i0, i1 = base + b0 * nd, base + ((b0 + 1) % nb) * nd
    out = (flat[i0] * (1 - wd) + flat[i0 + 1] * wd) * (1 - wb) + (flat[i1] * (1 - wd) + flat[i1 + 1] * wd) * wb
    return torch.where(dist < radius, torch.zeros_like(out), out)


def min_time_table(offsets: torch.Tensor, limit: SlotLimit, *, robot: LeaderConfig | None = None,
                   world: WorldConfig | None = None, speed_steps: int = 4, steer_steps: int = 4,
                   bearing_bins: int = 180, dist_bins: int = 192, max_dist: float = 30.0, max_iters: int = 300,
                   tol: float = 1e-3, chunk: int = 16, edge_chunk: int = 256, progress=None,
                   grid: str = "uniform") -> MinTimeTable:
    """Solve the module docstring's ``V`` for a formation ``offsets [N, 2]`` under ``limit`` on the move grid
    ``grid`` (:func:`~hhypidrl.leader_relaxation.move_grid`) by value iteration until no entry changes by more than
    ``tol`` steps (or ``max_iters``). ``progress``: called with ``(iteration, largest change)`` after each sweep."""
    robot, world = robot or LeaderConfig(), world or WorldConfig()
    grid = move_grid(offsets, limit, robot, world.dt, speed_steps, steer_steps, grid)
    keep = reachable_states(grid)
    states = keep.nonzero().view(-1)
    row_of = torch.full((keep.numel(),), -1, dtype=torch.long)
    row_of[states] = torch.arange(states.numel())
    R, dt, r = states.numel(), world.dt, robot.target_radius
    u = torch.linspace(math.sqrt(r), math.sqrt(max_dist), dist_bins)
    bearing = torch.arange(bearing_bins, dtype=torch.float32) * (2 * math.pi / bearing_bins) - math.pi
    Bg, Dg = bearing[:, None].expand(bearing_bins, dist_bins).reshape(-1), (u * u)[None, :].expand(
        bearing_bins, dist_bins).reshape(-1)
    speeds = grid.speeds.float()[states // grid.angles.numel()]
    turns = (speeds * torch.tan(grid.angles.float()[states % grid.angles.numel()]) / robot.wheelbase * dt)
    ok = grid.feasible[states]
    src = torch.arange(R)[:, None].expand_as(ok)[ok]                             # the feasible moves as edges
    dst = row_of[grid.successor[states]][ok]
    V = torch.zeros(R, bearing_bins, dist_bins)
    P = bearing_bins * dist_bins
    it, change = 0, math.inf
    while it < max_iters and change > tol:
        W = torch.empty(R, P)
        for a in range(0, R, chunk):
            b = min(a + chunk, R)
            d1, b1 = target_after_move(Dg, Bg, speeds[a:b, None], turns[a:b, None], dt)
            W[a:b] = _interpolate(V, torch.arange(a, b)[:, None], d1, b1, r, max_dist)
        best = torch.full((R, P), math.inf)
        for a in range(0, src.numel(), edge_chunk):
            e = slice(a, a + edge_chunk)
            best.scatter_reduce_(0, src[e, None].expand(-1, P), W[dst[e]], "amin")
        new = (1.0 + best).clamp(max=TRAPPED).view(R, bearing_bins, dist_bins)
        change = float((new - V).abs().max())
        V, it = new, it + 1
        if progress is not None:
            progress(it, change)
    return MinTimeTable(V, states, row_of, grid, r, max_dist, dt, it, change)


TABLE_MARGIN = 1e-3    # the table's limit below the env's, which aims at 1 - accel_feasibility.MARGIN of it


def table_limit(feasibility, dt: float) -> SlotLimit:
    """The design limit of a :class:`~hhypidrl.config.FeasibilityConfig` (:func:`~hhypidrl.leader_relaxation.
    design_limit`) shrunk by ``TABLE_MARGIN``: the table's moves then pass the env's own limit unchanged after the
    action's float32 round trip, so the leader stays on the grid."""
    d = design_limit(feasibility, dt)
    speed = None if d.max_slot_speed is None else d.max_slot_speed * (1 - TABLE_MARGIN)
    return SlotLimit(d.max_change * (1 - TABLE_MARGIN), d.hold_share, speed)


def table_meta(offsets: torch.Tensor, limit: SlotLimit, robot: LeaderConfig, world: WorldConfig, **resolution) -> dict:
    """What a table was solved for, as plain values: a saved table is only used for the same. ``grid`` is kept only
    where it is not ``"uniform"`` (the tables saved before the curvature grid have none)."""
    if resolution.get("grid", "uniform") == "uniform":
        resolution.pop("grid", None)
    return {"offsets": [[float(x) for x in row] for row in offsets.tolist()], "max_change": limit.max_change,
            "hold_share": limit.hold_share, "max_slot_speed": limit.max_slot_speed, "robot": robot.to_dict(),
            "dt": world.dt, **resolution}


def save_table(table: MinTimeTable, path, meta: dict) -> None:
    """Write ``table``'s value with ``meta`` (:func:`table_meta`) to ``path`` (``torch.save``, tensors and plain
    values only)."""
    torch.save({"value": table.value.contiguous(), "iterations": table.iterations, "residual": table.residual,
                "meta": meta}, path)


RESOLUTION = ("speed_steps", "steer_steps", "bearing_bins", "dist_bins", "max_dist")


def _read(path) -> dict:
    """A saved table's dict, read with ``weights_only=True`` (tensors and plain values, no pickled objects)."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: not a saved min-time table ({type(e).__name__})") from None
    if not isinstance(saved, dict) or not {"value", "iterations", "residual", "meta"} <= saved.keys() or \
            not isinstance(saved["meta"], dict) or not set(RESOLUTION) <= saved["meta"].keys():
        raise ValueError(f"{path}: not a saved min-time table (keys value, iterations, residual, meta)")
    return saved


def load_table(path, meta: dict, grid: MoveGrid | None = None) -> MinTimeTable:
    """The table saved at ``path`` if it was solved for ``meta`` (:func:`table_meta`; ``grid``: its move grid, if
    built already); ``ValueError`` naming what differs otherwise. Checked before use."""
    saved = _read(path)
    if saved["meta"] != meta:
        diff = sorted(k for k in set(meta) | set(saved["meta"]) if saved["meta"].get(k) != meta.get(k))
        raise ValueError(f"{path}: solved for another problem ({', '.join(diff)} differ); give another file")
    if grid is None:
        grid = move_grid(torch.tensor(meta["offsets"], dtype=torch.float64),
                         SlotLimit(meta["max_change"], meta["hold_share"], meta["max_slot_speed"]),
                         LeaderConfig(**meta["robot"]), meta["dt"], meta["speed_steps"], meta["steer_steps"],
                         meta.get("grid", "uniform"))
    keep = reachable_states(grid)
    value = saved["value"]
    shape = (int(keep.sum()), meta["bearing_bins"], meta["dist_bins"])
    if not isinstance(value, torch.Tensor) or value.dtype != torch.float32 or tuple(value.shape) != shape or \
            not bool(torch.isfinite(value).all()) or bool((value < 0).any()):
        raise ValueError(f"{path}: its value is not a finite, non-negative float32 tensor of shape {list(shape)}")
    states = keep.nonzero().view(-1)
    row_of = torch.full((keep.numel(),), -1, dtype=torch.long)
    row_of[states] = torch.arange(states.numel())
    return MinTimeTable(value, states, row_of, grid, float(meta["robot"]["target_radius"]), float(meta["max_dist"]),
                        float(meta["dt"]), int(saved["iterations"]), float(saved["residual"]))


def load_table_for(path, feasibility, robot: LeaderConfig, world: WorldConfig) -> MinTimeTable:
    """The table at ``path`` (at whatever resolution it was solved) if it was solved for the limit of a
    :class:`~hhypidrl.config.FeasibilityConfig` (:func:`table_limit`) for its formation, ``robot`` and ``world``."""
    saved = _read(path)["meta"]
    resolution = {k: saved[k] for k in RESOLUTION} | {"grid": saved.get("grid", "uniform")}
    offsets = formation_offsets(feasibility.formation).double()
    limit = table_limit(feasibility, world.dt)
    return load_table(path, table_meta(offsets, limit, robot, world, **resolution))
