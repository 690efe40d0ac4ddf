"""Formation feasibility of the leader's motion (issue 12) as pure batched tensor functions.

A slot ``r = (X, Y)`` of the leader frame moves, while the leader drives at speed ``v`` and turns at yaw
rate ``omega``, at ``u = v e_x + omega J r = (v - omega Y, omega X)`` in ``O_L``, so

    |u|^2 = |r|^2 omega^2 - 2 v Y omega + v^2,

a quadratic in ``omega``. A follower limited to ``v_f,max`` can stay on its slot only while
``|u| <= s = kappa v_f,max``: per slot an interval of ``omega`` in closed form, intersected over the slots
(:func:`yaw_rate_interval`). The leader controls ``omega`` through its steering angle: its step sets
``omega = v tan(phi) / L_d`` with the *new* ``v, phi`` (:func:`hhypidrl.kinematics.ackermann_step`). In
curvature ``k = tan(phi) / L_d``, ``|u_i| = v |e_x + k J r_i|``, so a curvature allows the speeds
``v <= s / g(k)`` with ``g(k) = max_i |e_x + k J r_i|`` (:func:`speed_factor`), a convex function of ``k``.

:func:`limit_leader_action` turns this into a limit on the leader's normalised action ``[a, delta]``,
applied to the quantities of the step: the new speed ``clamp(v + a a_max dt, 0, v_max)`` and the new
steering angle, which moves toward ``delta phi_max`` by at most ``phi_rate dt`` (the current ``phi`` cannot
jump). Keeping a feasible state is always possible (the same ``v, phi`` stay feasible), so a leader that
starts at rest never needs to brake harder than ``a_max``. Shapes: leader quantities ``[...]``, offsets
``[..., N, 2]`` whose leading dims broadcast against them: ``[N, 2]`` (one formation for all) or ``[B, N, 2]``
with leader quantities ``[B]`` (a formation per world, all with the same ``N``).
"""
from __future__ import annotations

import torch

from .config import LeaderConfig
from .kinematics import next_speed_and_steer

INF = float("inf")
MARGIN = 1e-5  # limit_leader_action aims at s (1 - MARGIN): the step's float32 rounding (~1e-7) stays below s


def slot_speeds(v: torch.Tensor, omega: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``|v e_x + omega J r_i|`` ``[..., N]``: the speed of every slot for leader speed and yaw rate ``[...]``,
    offsets ``[..., N, 2]``."""
    r = offsets.to(v)
    return torch.hypot(v.unsqueeze(-1) - omega.unsqueeze(-1) * r[..., 1], omega.unsqueeze(-1) * r[..., 0])


def yaw_rate_interval(v: torch.Tensor, offsets: torch.Tensor, max_slot_speed: float) -> tuple[torch.Tensor, ...]:
    """The exact interval ``[lo, hi]`` (each ``[...]``) of yaw rates at speed ``v [...]`` that keeps every slot
    at most ``max_slot_speed`` fast (offsets ``[..., N, 2]``); empty where ``lo > hi``.

    Slot ``i``: ``omega = (v Y_i +- sqrt(|r_i|^2 s^2 - v^2 X_i^2)) / |r_i|^2``, no real ``omega`` where the
    root is negative; a slot at the leader (``r_i = 0``) allows every ``omega`` if ``v <= s``, none else.
    """
    r = offsets.to(v)
    x, y = r[..., 0], r[..., 1]
    a = (r * r).sum(-1)
    vv = v.unsqueeze(-1)
    disc = a * max_slot_speed ** 2 - (vv * x) ** 2
    root = disc.clamp_min(0.0).sqrt()
    a_safe = torch.where(a > 0, a, torch.ones_like(a))
    lo = torch.where(disc >= 0, (vv * y - root) / a_safe, torch.full_like(disc, INF))
    hi = torch.where(disc >= 0, (vv * y + root) / a_safe, torch.full_like(disc, -INF))
    ok_at_leader = vv <= max_slot_speed
    lo = torch.where(a > 0, lo, torch.where(ok_at_leader, -INF, INF))
    hi = torch.where(a > 0, hi, torch.where(ok_at_leader, INF, -INF))
    return lo.amax(-1), hi.amin(-1)


def curvature_interval(v: torch.Tensor, offsets: torch.Tensor, max_slot_speed: float) -> tuple[torch.Tensor, ...]:
    """The interval of curvatures ``k = tan(phi) / L_d`` with ``v k`` in :func:`yaw_rate_interval`; every
    curvature where ``v = 0`` (the leader does not turn); empty where ``lo > hi``."""
    lo, hi = yaw_rate_interval(v, offsets, max_slot_speed)
    moving = v > 0
    v_safe = torch.where(moving, v, torch.ones_like(v))
    return (torch.where(moving, lo / v_safe, torch.full_like(v, -INF)),
            torch.where(moving, hi / v_safe, torch.full_like(v, INF)))


def speed_factor(k: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``g(k) = max_i |e_x + k J r_i| = max_i sqrt((1 - k Y_i)^2 + (k X_i)^2)`` ``[...]``: the fastest slot's
    speed per unit leader speed at curvature ``k [...]``, offsets ``[..., N, 2]``."""
    r = offsets.to(k)
    kk = k.unsqueeze(-1)
    return torch.hypot(1.0 - kk * r[..., 1], kk * r[..., 0]).amax(-1)


def curvature_candidates(offsets: torch.Tensor) -> torch.Tensor:
    """Where ``g`` can have its minimum on an interval besides the ends, ``[..., C]`` for offsets ``[..., N, 2]``
    (``C = 1 + N + N (N - 1) / 2``): ``0``, each slot's own minimiser ``Y_i / |r_i|^2`` and each crossing
    ``2 (Y_i - Y_j) / (|r_i|^2 - |r_j|^2)`` of two slots' ``g_i^2``.

    ``g^2`` is the maximum of the convex quadratics ``g_i^2``; on an interval its minimum lies at an end, at a
    stationary point of one of them, or where two of them cross, so these points and the ends are enough.
    """
    r = offsets.double()
    a, y = (r * r).sum(-1), r[..., 1]
    own = torch.where(a > 0, y / torch.where(a > 0, a, torch.ones_like(a)), torch.zeros_like(a))
    i, j = torch.triu_indices(r.shape[-2], r.shape[-2], 1, device=r.device)
    da = a[..., i] - a[..., j]
    cross = torch.where(da != 0, 2 * (y[..., i] - y[..., j]) / torch.where(da != 0, da, torch.ones_like(da)),
                        torch.zeros_like(da))
    return torch.cat((a.new_zeros(*a.shape[:-1], 1), own, cross), -1).to(offsets.dtype)


def least_speed_factor(k_lo: torch.Tensor, k_hi: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``(min g, argmin)`` of :func:`speed_factor` over ``[k_lo, k_hi]`` (each ``[...]``, ``k_lo <= k_hi``),
    offsets ``[..., N, 2]``, exact: evaluated at the ends and at the :func:`curvature_candidates` inside."""
    cand = curvature_candidates(offsets).to(k_lo)
    lo, hi = k_lo.unsqueeze(-1), k_hi.unsqueeze(-1)
    inner = torch.minimum(torch.maximum(cand, lo), hi)
    ks = torch.cat((lo.expand_as(inner[..., :1]), hi.expand_as(inner[..., :1]), inner), -1)
    g = speed_factor(ks, offsets.unsqueeze(-3))                                 # one formation per row of ks
    best = g.argmin(-1, keepdim=True)
    return g.gather(-1, best).squeeze(-1), ks.gather(-1, best).squeeze(-1)


def steering_interval(v: torch.Tensor, offsets: torch.Tensor, max_slot_speed: float,
                      robot: LeaderConfig) -> tuple[torch.Tensor, ...]:
    """Steering angles ``[phi_lo, phi_hi]`` (each ``[...]``, within ``+-phi_max``) that keep every slot at most
    ``max_slot_speed`` fast at speed ``v``; empty where ``phi_lo > phi_hi``."""
    k_lo, k_hi = curvature_interval(v, offsets, max_slot_speed)
    lim = robot.max_steer
    return (torch.atan(robot.wheelbase * k_lo).clamp(-lim, lim), torch.atan(robot.wheelbase * k_hi).clamp(-lim, lim))


def limit_features(v: torch.Tensor, phi: torch.Tensor, offsets: torch.Tensor, max_slot_speed: float,
                   robot: LeaderConfig) -> torch.Tensor:
    """``[phi, phi_lo, phi_hi] / phi_max`` ``[..., 3]``: the steering angle and :func:`steering_interval` at the
    current speed (an empty interval, possible only above ``max_slot_speed``, is shown as its midpoint)."""
    lo, hi = steering_interval(v, offsets, max_slot_speed, robot)
    mid = 0.5 * (lo + hi)
    empty = lo > hi
    lo, hi = torch.where(empty, mid, lo), torch.where(empty, mid, hi)
    return torch.stack(torch.broadcast_tensors(phi, lo, hi), -1) / robot.max_steer


def limit_leader_action(action: torch.Tensor, v: torch.Tensor, phi: torch.Tensor, offsets: torch.Tensor, *,
                        max_slot_speed: float, robot: LeaderConfig, dt: float,
                        gives_way: str = "speed") -> torch.Tensor:
    """The leader action ``[..., 2]`` (normalised ``[a, delta]``) limited so that after the step from speed
    ``v`` and steering angle ``phi`` (``[...]``) every slot of ``offsets [..., N, 2]`` moves at most
    ``max_slot_speed`` fast.

    Let ``v+`` and ``phi+`` be what the step makes of the command, ``[phi_-, phi_^]`` the angles the rate limit
    lets ``phi`` reach, and ``v_-`` the speed after full braking. ``gives_way="speed"``: ``v+`` is capped at
    the speed feasible at ``phi+`` (no lower than ``v_-``), and ``phi+`` clipped only where that is not enough.
    ``"steering"``: ``v+`` is capped at the largest feasible speed over the reachable angles (no lower than
    ``v_-``), then ``phi+`` is clipped into the angles feasible at that speed. Where no reachable angle is
    feasible even so (only from an infeasible state), the reachable angle with the slowest fastest slot is
    taken. Components the limit does not change are returned as given. The limit aims at
    ``max_slot_speed (1 - MARGIN)`` so that the step's rounding does not carry a slot past ``max_slot_speed``.
    """
    max_slot_speed = max_slot_speed * (1.0 - MARGIN)
    a_cmd, steer_cmd = action.clamp(-1.0, 1.0).unbind(-1)
    a_max, v_max, phi_max, wb = robot.max_accel, robot.max_speed, robot.max_steer, robot.wheelbase
    dphi = robot.max_steer_rate * dt
    v_des, phi_des = next_speed_and_steer(v, phi, a_cmd, steer_cmd, dt=dt, max_speed=v_max, max_accel=a_max,
                                          max_steer=phi_max, max_steer_rate=robot.max_steer_rate)
    v_floor = (v - a_max * dt).clamp(0.0, v_max)
    k_des = torch.tan(phi_des) / wb
    k_lo_r = torch.tan((phi - dphi).clamp(-phi_max, phi_max)) / wb
    k_hi_r = torch.tan((phi + dphi).clamp(-phi_max, phi_max)) / wb
    g_min, k_best = least_speed_factor(k_lo_r, k_hi_r, offsets)
    g_cap = speed_factor(k_des, offsets) if gives_way == "speed" else g_min
    v_cap = max_slot_speed / g_cap
    v_new = torch.minimum(v_des, torch.maximum(v_cap, v_floor))
    k_lo, k_hi = curvature_interval(v_new, offsets, max_slot_speed)
    lo, hi = torch.maximum(k_lo, k_lo_r), torch.minimum(k_hi, k_hi_r)
    reachable = lo <= hi
    k_new = torch.where(reachable, torch.minimum(torch.maximum(k_des, lo), hi), k_best)
    steer_limited = ~reachable | (k_des < lo) | (k_des > hi)
    steer = torch.where(steer_limited, torch.atan(wb * k_new) / phi_max, steer_cmd)
    accel = torch.where(v_new < v_des, ((v_new - v) / (a_max * dt)).clamp(-1.0, 1.0), a_cmd)
    return torch.stack((accel, steer), -1)
