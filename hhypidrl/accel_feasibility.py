"""Acceleration feasibility of the leader's motion (SPEC §13, issue 19) as pure batched tensor functions.

A follower on its slot ``r = (X, Y)`` moves over the leader's step ``t -> t+1`` with the slot's displacement per
``dt``. The leader's Euler step (:func:`hhypidrl.kinematics.ackermann_step`) moves it ``v' dt`` along its heading
``theta`` and turns it by ``omega' dt`` (``v', phi'`` the step's new speed and steering angle, ``omega' = v' tan(phi')
/ L_d``), so in the leader frame at ``t`` the slot's velocity over the step is

    u' = v' e_x + (R(omega' dt) - I) r / dt,

and over the previous step (speed ``v``, yaw rate ``omega = v tan(phi) / L_d``, the current state, heading
``theta - omega dt``) it was ``u = R(-omega dt) (v e_x + (R(omega dt) - I) r / dt)``. A follower whose velocity may
change by at most ``a_f dt`` per step can stay on its slot only while

    |u' - u| = |v' e_x - v R(-omega dt) e_x + (R(omega' dt) + R(-omega dt) - 2 I) r / dt| <= kappa_a a_f dt

for every slot: this is the exact one-step condition for the env's discrete model (SPEC §13 writes its continuous
form, ``R(theta') (v' e_x + omega' J r) - R(theta) (v e_x + omega J r)``, equal to first order in ``dt``). It is a
condition on the next ``(v', phi')`` given the current ``(v, phi)``, independent of the pose.

Holding ``v, phi`` is not always feasible under that condition alone: a steady turn asks ``|u| omega`` of every slot
(the change of holding, ``|u_hold - u|``), and a leader that turns up to the limit is trapped where every change of
steering or speed adds to it (measured: a scripted pursuit stuck at full lock, 9.5 % success). So the limit also
keeps the *next* state holdable with room to spare: ``|u_hold(v', phi')| <= eta kappa_a a_f dt``, ``eta`` the hold
share (``FeasibilityConfig.accel_hold_share``, default 0.5). By induction, from rest, holding is then always
feasible and leaves ``(1 - eta)`` of the budget for any change. :func:`limit_leader_accel` limits the leader's action
to both: from an *anchor* (holding, or where holding is infeasible, e.g. after a change of config, the reachable
command with the least violation on a grid: what yields then is the slot acceleration, as little as the grid finds)
it bisects along the straight line to the command and keeps the last feasible point.
Shapes: leader quantities ``[...]``, offsets ``[..., N, 2]`` whose leading dims broadcast against them: ``[N, 2]``
(one formation for all) or ``[B, N, 2]`` with leader quantities ``[B]`` (a formation per world, the same ``N``).
"""
from __future__ import annotations

import torch

from .config import LeaderConfig
from .feasibility import slot_speeds
from .kinematics import next_speed_and_steer

MARGIN = 1e-4          # the limit aims at max_change (1 - MARGIN): the action's float round trip stays below it
LINE_POINTS = 32       # the line search tries 32 points along the command, then 31 between the best and the next
GRID = (5, 21)         # fallback anchors: speeds x steering angles over the reachable box


def _turn(v: torch.Tensor, phi: torch.Tensor, wheelbase: float, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``cos, sin`` of the step's turn ``omega dt = v tan(phi) dt / L_d``, each ``[..., 1]`` (for the slot axis)."""
    w = (v * torch.tan(phi) / wheelbase * dt).unsqueeze(-1)
    return torch.cos(w), torch.sin(w)


def _parts(v, phi, r, wheelbase: float, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """For a state ``(v, phi)`` (``[...]``) and slots ``r [..., N, 2]``, both ``[..., N, 2]`` with one turn
    ``omega dt`` computed:
    ``v e_x + R(omega dt) r / dt`` (the slot velocity over the step *from* it, plus ``r / dt``) and
    ``v R(-omega dt) e_x + (2 I - R(-omega dt)) r / dt`` (over the step *to* it, plus ``r / dt``), so that
    ``u' - u`` is the first of the next state minus the second of the current one."""
    c, s = _turn(v, phi, wheelbase, dt)
    x, y = r[..., 0], r[..., 1]
    vv = v.unsqueeze(-1)
    nxt = torch.stack((vv + (c * x - s * y) / dt, (s * x + c * y) / dt), -1)
    prev = torch.stack((vv * c + (2 * x - (c * x + s * y)) / dt, -vv * s + (2 * y - (-s * x + c * y)) / dt), -1)
    return nxt, prev


def slot_velocity_change(v: torch.Tensor, phi: torch.Tensor, v_next: torch.Tensor, phi_next: torch.Tensor,
                         offsets: torch.Tensor, *, wheelbase: float, dt: float) -> torch.Tensor:
    """``u' - u`` ``[..., N, 2]`` in the leader frame at ``t``: how much every slot's velocity changes between the
    leader's last step (state ``v, phi``) and its next one (``v_next, phi_next``), all ``[...]``; offsets
    ``[..., N, 2]``."""
    r = offsets.to(v)
    return _parts(v_next, phi_next, r, wheelbase, dt)[0] - _parts(v, phi, r, wheelbase, dt)[1]


def max_slot_velocity_change(v, phi, v_next, phi_next, offsets, *, wheelbase: float, dt: float) -> torch.Tensor:
    """``max_i |u'_i - u_i|`` ``[...]`` of :func:`slot_velocity_change` [m/s per step]."""
    return slot_velocity_change(v, phi, v_next, phi_next, offsets, wheelbase=wheelbase, dt=dt).norm(dim=-1).amax(-1)


class _Violation:
    """How far candidate next states ``(v1, phi1)`` (``[..., K]``) are from feasible from the current ``v, phi``
    (``[...]``, offsets ``[..., N, 2]``) [m/s]: ``<= 0`` where the step's change, the hold after it and (if given)
    the speed are within their limits. The current state's part is computed once."""

    def __init__(self, v, phi, offsets, max_change: float, hold_share: float, max_slot_speed: float | None,
                 robot: LeaderConfig, dt: float):
        r = offsets.to(v)
        self.r, self.wb, self.dt = r.unsqueeze(-3), robot.wheelbase, dt          # [..., 1, N, 2]: one per candidate
        self.prev = _parts(v, phi, r, self.wb, dt)[1].unsqueeze(-3)               # [..., 1, N, 2]
        self.max_change, self.hold_share, self.max_slot_speed = max_change, hold_share, max_slot_speed

    def __call__(self, v1: torch.Tensor, phi1: torch.Tensor) -> torch.Tensor:
        nxt, prev_of_next = _parts(v1, phi1, self.r, self.wb, self.dt)
        out = (nxt - self.prev).norm(dim=-1).amax(-1) - self.max_change
        hold = (nxt - prev_of_next).norm(dim=-1).amax(-1)
        out = torch.maximum(out, hold - self.hold_share * self.max_change)
        if self.max_slot_speed is not None:
            speed = slot_speeds(v1, v1 * torch.tan(phi1) / self.wb, self.r).amax(-1) - self.max_slot_speed
            out = torch.maximum(out, speed)
        return out


def move_violation(v, phi, v_next, phi_next, offsets, *, max_change: float, hold_share: float,
                   max_slot_speed: float | None, robot: LeaderConfig, dt: float) -> torch.Tensor:
    """How far the moves to ``(v_next, phi_next)`` (``[..., K]``) from ``(v, phi)`` (``[...]``) are from feasible
    [m/s], ``<= 0`` where feasible: the step's slot velocity change within ``max_change``, the hold of the next state
    within ``hold_share max_change`` (``math.inf`` turns that bound off) and, if given, slot speeds within
    ``max_slot_speed``. The condition :func:`limit_leader_accel` limits the action to."""
    return _Violation(v, phi, offsets, max_change, hold_share, max_slot_speed, robot, dt)(v_next, phi_next)


def _line_search(anchor, goal, violation: _Violation) -> tuple[torch.Tensor, torch.Tensor]:
    """The point ``anchor + lam (goal - anchor)`` (pairs ``(v', phi')`` of ``[...]``) with the largest feasible
    ``lam`` found on a grid of ``LINE_POINTS`` and a second grid after the best point (resolution ``1 / 32^2``);
    ``lam = 0`` (the anchor) where none is feasible."""
    k = LINE_POINTS
    base = torch.linspace(0.0, 1.0, k + 1, dtype=anchor[0].dtype, device=anchor[0].device)[1:]
    at = lambda lam: (anchor[0].unsqueeze(-1) + lam * (goal[0] - anchor[0]).unsqueeze(-1),  # noqa: E731
                      anchor[1].unsqueeze(-1) + lam * (goal[1] - anchor[1]).unsqueeze(-1))
    lam = torch.zeros_like(anchor[0])
    for grid in (base, None):
        if grid is None:
            grid = (lam.unsqueeze(-1) + base[:-1] / k).clamp(max=1.0)
        ok = violation(*at(grid.expand(*lam.shape, grid.shape[-1]))) <= 0
        best = torch.where(ok, grid.expand_as(ok), torch.zeros_like(ok, dtype=grid.dtype)).amax(-1)
        lam = torch.maximum(lam, best)
    return anchor[0] + lam * (goal[0] - anchor[0]), anchor[1] + lam * (goal[1] - anchor[1])


def _reachable(v, phi, robot: LeaderConfig, dt: float) -> tuple[torch.Tensor, ...]:
    """The box of next ``(v', phi')`` one step can reach: ``(v_lo, v_hi, phi_lo, phi_hi)``."""
    dv, dphi = robot.max_accel * dt, robot.max_steer_rate * dt
    return ((v - dv).clamp(0.0, robot.max_speed), (v + dv).clamp(0.0, robot.max_speed),
            (phi - dphi).clamp(-robot.max_steer, robot.max_steer), (phi + dphi).clamp(-robot.max_steer, robot.max_steer))


def _anchor(v, phi, goal, violation: _Violation, robot: LeaderConfig, dt: float) -> tuple:
    """Holding ``(v, phi)`` where feasible, else the grid point of the reachable box that is feasible and nearest
    to ``goal`` or, where none is, has the least violation."""
    v_lo, v_hi, p_lo, p_hi = _reachable(v, phi, robot, dt)
    gv = torch.linspace(0.0, 1.0, GRID[0], dtype=v.dtype, device=v.device)
    gp = torch.linspace(0.0, 1.0, GRID[1], dtype=v.dtype, device=v.device)
    cv = (v_lo.unsqueeze(-1) + gv * (v_hi - v_lo).unsqueeze(-1)).unsqueeze(-1).expand(*v.shape, GRID[0], GRID[1])
    cp = (p_lo.unsqueeze(-1) + gp * (p_hi - p_lo).unsqueeze(-1)).unsqueeze(-2).expand(*v.shape, GRID[0], GRID[1])
    cv = torch.cat((v.unsqueeze(-1), cv.reshape(*v.shape, -1)), -1)              # holding first
    cp = torch.cat((phi.unsqueeze(-1), cp.reshape(*v.shape, -1)), -1)
    viol = violation(cv, cp)
    dist = ((cv - goal[0].unsqueeze(-1)) / (robot.max_accel * dt)) ** 2 + \
        ((cp - goal[1].unsqueeze(-1)) / (robot.max_steer_rate * dt)) ** 2
    score = torch.where(viol <= 0, dist, 1e6 + viol)
    score[..., 0] = torch.where(viol[..., 0] <= 0, -1.0, score[..., 0])           # hold wins where feasible
    best = score.argmin(-1, keepdim=True)
    return cv.gather(-1, best).squeeze(-1), cp.gather(-1, best).squeeze(-1)


def _broadcast(v, phi, offsets) -> tuple[torch.Tensor, torch.Tensor]:
    """``v, phi`` expanded (views) to the leading dims of ``offsets [..., N, 2]`` too."""
    shape = torch.broadcast_shapes(v.shape, phi.shape, offsets.shape[:-2])
    return v.expand(shape), phi.expand(shape)


def command_targets(action: torch.Tensor, v: torch.Tensor, phi: torch.Tensor, robot: LeaderConfig,
                    dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """What the leader's step makes of ``action [..., 2]`` from ``v, phi``: the new ``(v', phi')``."""
    return next_speed_and_steer(v, phi, action[..., 0], action[..., 1], dt=dt, max_speed=robot.max_speed,
                                max_accel=robot.max_accel, max_steer=robot.max_steer,
                                max_steer_rate=robot.max_steer_rate)


def _axis_fallback(anchor, goal, found, violation: _Violation, robot: LeaderConfig, dt: float) -> tuple:
    """Where the line search ``found`` no move off ``anchor``: the nearest to ``goal`` (in steps of ``a_max dt``
    and of the steering rate) of ``found`` and the farthest feasible points toward the goal's steering angle alone
    and toward its speed alone; ``found`` elsewhere (and without the two searches where no row is stuck)."""
    stuck = (found[0] == anchor[0]) & (found[1] == anchor[1])
    if not bool(stuck.any()):
        return found
    cands = (found, _line_search(anchor, (anchor[0], goal[1]), violation),
             _line_search(anchor, (goal[0], anchor[1]), violation))
    dv, dphi = robot.max_accel * dt, robot.max_steer_rate * dt
    dist = torch.stack([((c[0] - goal[0]) / dv) ** 2 + ((c[1] - goal[1]) / dphi) ** 2 for c in cands], -1)
    best = dist.argmin(-1, keepdim=True)
    pick = lambda i: torch.stack([c[i] for c in cands], -1).gather(-1, best).squeeze(-1)  # noqa: E731
    return torch.where(stuck, pick(0), found[0]), torch.where(stuck, pick(1), found[1])


def limit_leader_accel(action: torch.Tensor, v: torch.Tensor, phi: torch.Tensor, offsets: torch.Tensor, *,
                       max_change: float, robot: LeaderConfig, dt: float, hold_share: float = 0.5,
                       max_slot_speed: float | None = None, axis_fallback: bool = False) -> torch.Tensor:
    """The leader action ``[..., 2]`` limited so that no slot's velocity changes by more than ``max_change``
    (``kappa_a a_f dt`` [m/s]) between the last step and this one, holding the next state changes none by more
    than ``hold_share max_change``, and (if given) no slot is faster than ``max_slot_speed`` after it. ``action``
    should already satisfy the speed limit (:func:`hhypidrl.feasibility.limit_leader_action`); rows whose command
    is feasible are returned unchanged. ``axis_fallback``: where that line yields no move at all, the nearest of the
    farthest feasible moves along the steering alone and the speed alone (:func:`_axis_fallback`).

    From the anchor (holding ``v, phi`` where feasible, see the module docstring) the command's ``(v', phi')`` is
    approached along the straight line, and the farthest feasible point found is turned back into an action.
    Shapes: ``v, phi`` ``[...]``, offsets ``[..., N, 2]`` (one formation, or one per world).
    """
    v, phi = _broadcast(v, phi, offsets)
    violation = _Violation(v, phi, offsets, max_change * (1.0 - MARGIN), hold_share, max_slot_speed, robot, dt)
    goal = command_targets(action, v, phi, robot, dt)
    changed = violation(goal[0].unsqueeze(-1), goal[1].unsqueeze(-1))[..., 0] > 0
    anchor = _anchor(v, phi, goal, violation, robot, dt)
    v1, phi1 = _line_search(anchor, goal, violation)
    if axis_fallback:
        v1, phi1 = _axis_fallback(anchor, goal, (v1, phi1), violation, robot, dt)
    accel = ((v1 - v) / (robot.max_accel * dt)).clamp(-1.0, 1.0)
    steer = (phi1 / robot.max_steer).clamp(-1.0, 1.0)
    return torch.where(changed.unsqueeze(-1), torch.stack((accel, steer), -1), action)


def accel_limit_features(v: torch.Tensor, phi: torch.Tensor, offsets: torch.Tensor, *, max_change: float,
                         robot: LeaderConfig, dt: float, hold_share: float = 0.5,
                         max_slot_speed: float | None = None) -> torch.Tensor:
    """``[dphi_lo, dphi_hi, dv_lo, dv_hi]`` ``[..., 4]``: how far the next steering angle may move (at the current
    speed) and the next speed (at the current angle) within the acceleration limit, as fractions of one step's
    steering rate and ``a_max dt`` (``0`` where holding is already infeasible). The policy sees the room it has.
    Shapes: ``v, phi`` ``[...]``, offsets ``[..., N, 2]``."""
    v, phi = _broadcast(v, phi, offsets)
    v4, phi4 = v.unsqueeze(-1).expand(*v.shape, 4), phi.unsqueeze(-1).expand(*v.shape, 4)
    violation = _Violation(v4, phi4, offsets.unsqueeze(-3), max_change * (1.0 - MARGIN), hold_share, max_slot_speed,
                           robot, dt)                                   # offsets [..., 1, N, 2] for the 4 rows
    v_lo, v_hi, p_lo, p_hi = _reachable(v, phi, robot, dt)
    goal = (torch.stack((v, v, v_lo, v_hi), -1), torch.stack((p_lo, p_hi, phi, phi), -1))
    v1, phi1 = _line_search((v4, phi4), goal, violation)
    dphi, dv = robot.max_steer_rate * dt, robot.max_accel * dt
    return torch.cat(((phi1[..., :2] - phi4[..., :2]) / dphi, (v1[..., 2:] - v4[..., 2:]) / dv), -1)
