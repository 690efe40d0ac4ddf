"""How fast could any leader reach its target under a follower acceleration limit? A relaxation (issue 19).

Reaching the target (``D < r``) from a start at distance ``D_0`` implies that the leader's displacement along the
start's line of sight exceeds ``D_0 - r``. Dropping everything else (the lateral offset, the walls, the target's
exact position) leaves a problem in the leader's speed ``v``, steering angle ``phi`` and heading relative to the line
of sight ``psi`` alone, the same for every start: the largest displacement ``H[T](psi_0)`` along the line of sight
after ``T`` steps from rest, by dynamic programming

    H[T](v, phi, psi) = max over feasible (v', phi') of  v' cos(psi) dt + H[T-1](v', phi', psi + omega' dt),

with the env's Euler step (:func:`hhypidrl.kinematics.ackermann_step`: the pose moves along the old heading with the
new speed, then turns by ``omega' = v' tan(phi') / L_d``). A move is feasible when it is within the leader's own
limits (``|v' - v| <= a_max dt``, ``|phi' - phi| <= steer rate dt``, the ranges) and keeps every slot's velocity
change within ``max_change`` (:func:`hhypidrl.accel_feasibility.slot_velocity_change`), and, optionally, the hold
bound and the slot speed limit of the library's design (:class:`hhypidrl.config.FeasibilityConfig`). A start then
needs at least ``min{T : H[T](psi_0) > D_0 - r}`` steps in the relaxation.

This is an *estimate*, not a certificate: the moves are a grid (``speed_steps`` x ``steer_steps`` per step's reach),
which can only make the relaxation slower than its continuous optimum, and ``psi`` is interpolated linearly
between ``heading_bins`` bins. Its use is the other direction: where even this estimate is below a step target, the
relaxation cannot prove the target out of reach.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .accel_feasibility import move_violation
from .config import LeaderConfig, WorldConfig


@dataclass(frozen=True)
class SlotLimit:
    """What a move may ask of the slots: ``|u' - u| <= max_change`` [m/s per step] for every slot; with
    ``hold_share`` also ``|u_hold(v', phi')| <= hold_share max_change`` (the library's hold bound); with
    ``max_slot_speed`` every slot's speed after the move within it [m/s]."""

    max_change: float
    hold_share: float | None = None
    max_slot_speed: float | None = None


def physical_limit(follower_max_accel: float, follower_max_speed: float, dt: float) -> SlotLimit:
    """Only what followers on their slots physically need: velocity changes within ``a_f dt``, speeds within
    ``v_f,max`` (no margin, no hold bound)."""
    return SlotLimit(follower_max_accel * dt, None, follower_max_speed)


def design_limit(feasibility, dt: float) -> SlotLimit:
    """The limit a :class:`~hhypidrl.config.FeasibilityConfig` with an acceleration limit applies: the margins
    ``kappa_accel``, ``kappa`` and the hold share ``accel_hold_share``."""
    return SlotLimit(feasibility.max_slot_accel * dt, feasibility.accel_hold_share, feasibility.max_slot_speed)


@dataclass(frozen=True)
class MoveGrid:
    """A ``(v, phi)`` grid (:func:`move_grid`; state ``s = iv * n_phi + ip`` at ``v = speeds[iv]``, ``phi =
    angles[ip]``, ``rest`` the state ``v = phi = 0``) and, per state ``[S]``, its moves ``[S, K]``: the successor
    state, whether the move is feasible, the new speed and the turn ``omega' dt``."""

    speeds: torch.Tensor
    angles: torch.Tensor
    successor: torch.Tensor
    feasible: torch.Tensor
    new_speed: torch.Tensor
    turn: torch.Tensor
    rest: int


GRIDS = ("uniform", "curvature")


def move_grid(offsets: torch.Tensor, limit: SlotLimit, robot: LeaderConfig, dt: float, speed_steps: int,
              steer_steps: int, kind: str = "uniform") -> MoveGrid:
    """The :class:`MoveGrid` of ``kind``, with every move within the leader's own reach per step (``a_max dt``, the
    steer rate's ``dt``) marked feasible where it keeps ``limit`` (:func:`hhypidrl.accel_feasibility.move_violation`),
    in float64.

    ``uniform``: spacing ``a_max dt / speed_steps`` and ``steer rate dt / steer_steps``, ``(2 speed_steps + 1) x
    (2 steer_steps + 1)`` moves per state. ``curvature``: speeds spaced so that ``speed_steps`` of them make the
    largest straight-line change ``min(a_max dt, max_change)`` (a uniform spacing wastes what lies between its last
    step and the limit), and as many angles as ``uniform``, spaced uniformly in ``sign(phi) sqrt|tan phi|``: a fast
    leader steers near straight ahead, where one steering step changes its slots' velocities in proportion to the
    speed and the steady turn its speed allows shrinks with the square of it."""
    if kind not in GRIDS:
        raise ValueError(f"move grid {kind!r}: one of {', '.join(GRIDS)}")
    dp = robot.max_steer_rate * dt / steer_steps
    half = math.floor(robot.max_steer / dp + 1e-9)
    if kind == "uniform":
        dv = robot.max_accel * dt / speed_steps
        vg = torch.arange(math.floor(robot.max_speed / dv + 1e-9) + 1, dtype=torch.float64) * dv
        pg = (torch.arange(2 * half + 1, dtype=torch.float64) - half) * dp
    else:
        n = math.ceil(robot.max_speed * speed_steps / min(robot.max_accel * dt, limit.max_change) - 1e-9)
        vg = torch.linspace(0.0, robot.max_speed, n + 1, dtype=torch.float64)
        root = torch.linspace(0.0, math.sqrt(math.tan(robot.max_steer)), half + 1, dtype=torch.float64)
        side = torch.atan(root * root)
        pg = torch.cat((-side.flip(0)[:-1], side))
    return _grid_moves(vg, pg, int(half), offsets, limit, robot, dt)


def _window(values: torch.Tensor, reach: float) -> int:
    """The most grid steps one move along sorted ``values`` takes within ``reach``, either way."""
    d = values[None, :] - values[:, None]
    tol = reach * (1 + 1e-9)
    return int(max(((d > 0) & (d <= tol)).sum(1).max(), ((d < 0) & (-d <= tol)).sum(1).max()))


def _grid_moves(vg: torch.Tensor, pg: torch.Tensor, half: int, offsets: torch.Tensor, limit: SlotLimit,
                robot: LeaderConfig, dt: float) -> MoveGrid:
    """The :class:`MoveGrid` on speeds ``vg`` and angles ``pg`` (``pg[half] = 0``): moves by up to the window of
    grid steps either way in each, inside the grid and the leader's reach, feasible under ``limit``."""
    nv, npf = vg.numel(), pg.numel()
    reach_v, reach_p = robot.max_accel * dt, robot.max_steer_rate * dt
    mv, mp = _window(vg, reach_v), _window(pg, reach_p)
    kv, kp = torch.arange(-mv, mv + 1), torch.arange(-mp, mp + 1)
    iv = (torch.arange(nv)[:, None, None, None] + kv[None, None, :, None]).expand(nv, npf, kv.numel(), kp.numel())
    ip = (torch.arange(npf)[None, :, None, None] + kp[None, None, None, :]).expand_as(iv)
    inside = (iv >= 0) & (iv < nv) & (ip >= 0) & (ip < npf)
    iv, ip = iv.clamp(0, nv - 1), ip.clamp(0, npf - 1)
    S = nv * npf
    v0, p0 = vg[:, None].expand(nv, npf).reshape(S), pg[None, :].expand(nv, npf).reshape(S)
    v1, p1 = vg[iv].reshape(S, -1), pg[ip].reshape(S, -1)
    inside = inside.reshape(S, -1) & ((v1 - v0[:, None]).abs() <= reach_v * (1 + 1e-9)) & \
        ((p1 - p0[:, None]).abs() <= reach_p * (1 + 1e-9))
    hold = math.inf if limit.hold_share is None else limit.hold_share
    violation = move_violation(v0, p0, v1, p1, offsets.to(torch.float64), max_change=limit.max_change,
                               hold_share=hold, max_slot_speed=limit.max_slot_speed, robot=robot, dt=dt)
    ok = inside & (violation <= 1e-12)
    return MoveGrid(vg, pg, (iv * npf + ip).reshape(S, -1), ok, v1, v1 * torch.tan(p1) / robot.wheelbase * dt, half)


def line_of_sight_progress(offsets: torch.Tensor, limit: SlotLimit, *, robot: LeaderConfig | None = None,
                           world: WorldConfig | None = None, max_steps: int = 160, speed_steps: int = 4,
                           steer_steps: int = 4, heading_bins: int = 360, chunk: int = 512,
                           grid: str = "uniform") -> dict:
    """``H [max_steps + 1, heading_bins]``: the largest displacement [m] along the line of sight after ``T`` steps
    from rest (``v = phi = 0``) for a start heading ``psi_0`` (``psi [heading_bins]``, ``[-pi, pi)``) relative to
    it, for a formation ``offsets [N, 2]`` under ``limit`` (the module docstring's relaxation) on the move grid
    ``grid`` (:func:`move_grid`). Also returns the grid's size and the share of its moves that are feasible."""
    robot, world = robot or LeaderConfig(), world or WorldConfig()
    dt = world.dt
    grid = move_grid(offsets, limit, robot, dt, speed_steps, steer_steps, grid)
    succ, ok = grid.successor, grid.feasible
    psi = torch.arange(heading_bins, dtype=torch.float64) * (2 * math.pi / heading_bins) - math.pi
    shift = grid.turn / (2 * math.pi / heading_bins)
    lo = torch.floor(shift)
    frac, lo = (shift - lo).unsqueeze(-1), lo.long()
    bins = torch.arange(heading_bins)
    step = grid.new_speed.unsqueeze(-1) * torch.cos(psi) * dt               # [S, K, bins]: along the old heading
    H = torch.zeros(succ.shape[0], heading_bins, dtype=torch.float64)
    start = grid.rest
    out = [H[start].clone()]
    for _ in range(max_steps):
        new = torch.empty_like(H)
        for a in range(0, H.shape[0], chunk):
            b = min(a + chunk, H.shape[0])
            nxt = H[succ[a:b]]                                                  # [s, K, bins]
            i0 = (bins + lo[a:b].unsqueeze(-1)) % heading_bins
            val = torch.gather(nxt, 2, i0) * (1 - frac[a:b]) + torch.gather(nxt, 2, (i0 + 1) % heading_bins) * frac[a:b]
            val = torch.where(ok[a:b].unsqueeze(-1), step[a:b] + val, torch.full_like(val, -math.inf))
            new[a:b] = val.amax(1)
        H = new
        out.append(H[start].clone())
    return {"H": torch.stack(out), "psi": psi, "grid": [int(grid.speeds.numel()), int(grid.angles.numel())],
            "feasible_share": float(ok.float().mean())}


def relaxed_steps(H: torch.Tensor, psi0: torch.Tensor, dist0: torch.Tensor, target_radius: float) -> torch.Tensor:
    """Per start, the first ``T`` with ``H[T](psi_0) > D_0 - r`` (``psi_0`` rounded to the nearest bin of ``H``'s
    ``[-pi, pi)`` grid), as float ``[B]``; ``inf`` where ``H`` ends first."""
    bins = H.shape[1]
    idx = torch.round((psi0.double() + math.pi) / (2 * math.pi / bins)).long() % bins
    reach = H[:, idx] > (dist0.double() - target_radius).unsqueeze(0)           # [T + 1, B]
    first = reach.float().argmax(0).double()
    return torch.where(reach.any(0), first, torch.full_like(first, math.inf))
