"""How well *any* controller could track a desired path under a speed *and* an acceleration limit: certified bounds
(SPEC §13, issue 19).

A follower with the actuator of ``FollowerConfig.max_accel`` (nominal conditions, ``saturation = "speed"``) moves as
``p_t = p_{t-1} + v_{t-1} dt`` with ``||v_k|| <= v_max`` and ``||v_k - v_{k-1}|| <= A = a_f dt``, from its start
velocity ``v_{-1}`` (zero at spawn). The least error sum against the leader's desired path ``d_t``

    E*_a = min_v  sum_{t=1..T} w_t ||p_t - d_t||      (w_t = 1 on the episode's steps, 0 past its end)

is a second-order cone program; an oracle knowing the whole path, without collisions, bounds every controller under
the same actuator from below. It is solved per problem with cvxpy and Clarabel, and bounded from both sides:

* **upper**: the solver's velocities, pushed through the actuator (project into the speed ball, then clip the change
  to ``A``: :func:`feasible_velocities`), give an exactly feasible path; its error sum is achievable.
* **lower**: weak duality, checked outside the solver (:func:`accel_dual_bound`). For any ``lambda_t`` with
  ``||lambda_t|| <= w_t`` and any ``eta_k`` (``eta_T = 0``), with ``r_t = d_t - p_0`` and
  ``Lambda_k = sum_{t>k} lambda_t``,

      E*_a >= -sum_t lambda_t . r_t - eta_0 . v_{-1} - A sum_k ||eta_k||
              - v_max sum_k ||dt Lambda_k + eta_k - eta_{k+1}||

  (``||x|| >= lambda . x``; ``eta_k`` prices ``z_k = v_k - v_{k-1}``, and a linear function over a ball of radius
  ``R`` is at least ``-R ||coefficient||``). ``lambda`` and ``eta`` are the solver's multipliers of the error and
  acceleration equalities (``lambda`` projected onto ``||lambda_t|| <= w_t``), so the bound holds whatever the
  solver's accuracy; at Clarabel's default tolerances the gap ``upper - lower`` is about 1e-7 of the error sum.

With ``A >= 2 v_max`` the acceleration limit never binds and ``E*_a`` is :func:`hhypidrl.oracle.tracking_bounds`'
``E*`` with ``step = v_max dt`` (``eta = 0`` turns the bound into :func:`hhypidrl.oracle.dual_bound`).
"""
from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import torch

from .oracle import _project


def _horizon(length: int, bucket: int, t_max: int) -> int:
    """The compiled horizon a problem of ``length`` valid steps runs on: ``length`` rounded up to ``bucket``."""
    return min(t_max, bucket * math.ceil(max(length, 1) / bucket))


class _Socp:
    """The cvxpy problem of one horizon ``T``, compiled once (DPP) and re-solved with new parameter values."""

    def __init__(self, horizon: int):
        t = horizon
        self.v, self.e, self.z = cp.Variable((t, 2)), cp.Variable((t, 2)), cp.Variable((t, 2))
        self.r, self.v_start = cp.Parameter((t, 2)), cp.Parameter((1, 2))
        self.w = cp.Parameter(t, nonneg=True)
        self.dt, self.v_max, self.a = (cp.Parameter(nonneg=True) for _ in range(3))
        self.err = self.e == self.dt * cp.cumsum(self.v, axis=0) - self.r          # e_t = p_t - d_t
        self.acc = self.z == self.v - cp.vstack((self.v_start, self.v[:-1]))       # z_k = v_k - v_{k-1}
        constraints = [self.err, self.acc, cp.norm(self.v, 2, axis=1) <= self.v_max,
                       cp.norm(self.z, 2, axis=1) <= self.a]
        self.problem = cp.Problem(cp.Minimize(self.w @ cp.norm(self.e, 2, axis=1)), constraints)

    def solve(self, r: np.ndarray, v_start: np.ndarray, w: np.ndarray, v_max: float, a: float,
              dt: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Solve for one problem; returns the solver's objective, velocities ``[T, 2]`` and multipliers ``lambda``
        (of ``e_t``) and ``eta`` (of ``z_k``), both ``[T, 2]``, signed as :func:`accel_dual_bound` takes them."""
        self.r.value, self.v_start.value, self.w.value = r, v_start[None], w
        self.dt.value, self.v_max.value, self.a.value = dt, v_max, a
        self.problem.solve(solver=cp.CLARABEL)
        if self.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            raise RuntimeError(f"accel_floor: the SOCP solver returned {self.problem.status}")
        return float(self.problem.value), self.v.value, -self.err.dual_value, -self.acc.dual_value


def feasible_velocities(v: torch.Tensor, v0: torch.Tensor, v_max: float, a: float) -> torch.Tensor:
    """Velocities ``[P, T, 2]`` the actuator can produce from ``v0 [P, 2]`` that follow ``v`` as closely as it allows:
    ``v_k = v_{k-1} + clip(proj(v_k) - v_{k-1}, ||.|| <= a)``, ``proj`` into the ``v_max`` ball (both ends in the
    ball keep the result in it); ``a = a_f dt``."""
    out, prev = [], _project(v0, torch.as_tensor(v_max, dtype=v.dtype))
    target = _project(v, torch.as_tensor(v_max, dtype=v.dtype))
    radius = torch.as_tensor(a, dtype=v.dtype)
    for k in range(v.shape[1]):
        prev = prev + _project(target[:, k] - prev, radius)
        out.append(prev)
    return torch.stack(out, 1)


def accel_dual_bound(lam: torch.Tensor, eta: torch.Tensor, p0: torch.Tensor, v0: torch.Tensor,
                     desired: torch.Tensor, valid: torch.Tensor, v_max: float, a: float, dt: float) -> torch.Tensor:
    """The weak-duality lower bound of the module docstring per problem (``[P]``) for multipliers ``lam``, ``eta``
    ``[P, T, 2]`` (any values: ``lam`` is projected onto the unit balls and zeroed where ``valid [P, T]`` is false
    first); ``a = a_f dt``."""
    lam = _project(lam, torch.ones((), dtype=lam.dtype)) * valid.unsqueeze(-1)
    tail = lam.flip(1).cumsum(1).flip(1)                       # Lambda_k = sum_{t >= k+1} lam_t, k = 0..T-1
    eta_next = torch.cat((eta[:, 1:], torch.zeros_like(eta[:, :1])), 1)
    r = desired - p0.unsqueeze(1)
    return (-(lam * r).sum((-1, -2)) - (eta[:, 0] * v0).sum(-1) - a * eta.norm(dim=-1).sum(-1)
            - v_max * (dt * tail + eta - eta_next).norm(dim=-1).sum(-1))


def _check_problem(who: str, p0, v0, desired, valid, v_max: float, a_f: float, dt: float) -> None:
    """One ``ValueError`` naming ``who`` for limits that are not finite and positive, shapes that do not match
    (``p0``, ``v0 [P, 2]``, ``desired [P, T, 2]``, ``valid [P, T]``) or a start velocity above ``v_max``."""
    if not (v_max > 0 and a_f > 0 and dt > 0) or not all(map(math.isfinite, (v_max, a_f, dt))):
        raise ValueError(f"{who}: v_max, a_f and dt must be finite and > 0, got {v_max}, {a_f}, {dt}")
    n, t_max = desired.shape[:2]
    if valid.shape != (n, t_max) or p0.shape != (n, 2) or v0.shape != (n, 2) or desired.shape[2:] != (2,):
        raise ValueError(f"{who}: shapes p0 {tuple(p0.shape)}, v0 {tuple(v0.shape)}, desired {tuple(desired.shape)}, "
                         f"valid {tuple(valid.shape)} do not match ([P, 2], [P, 2], [P, T, 2], [P, T])")
    if bool((v0.double().norm(dim=-1) > v_max * (1 + 1e-9)).any()):
        raise ValueError(f"{who}: a start velocity exceeds v_max = {v_max}")


def accel_tracking_bounds(p0: torch.Tensor, v0: torch.Tensor, desired: torch.Tensor, valid: torch.Tensor,
                          v_max: float, a_f: float, dt: float, bucket: int = 25) -> dict[str, torch.Tensor]:
    """Bounds on ``E*_a`` per problem for starts ``p0 [P, 2]``, start velocities ``v0 [P, 2]`` (``||v0|| <= v_max``),
    desired positions after each step ``desired [P, T, 2]``, a prefix mask ``valid [P, T]`` of the steps that count,
    the speed limit ``v_max`` [m/s], the acceleration limit ``a_f`` [m/s^2] and the step ``dt`` [s].

    One SOCP per problem, on the horizon of its valid steps rounded up to ``bucket`` (the steps past its end have
    weight 0; one compiled problem per horizon serves every problem of that horizon). Returns, each ``[P]`` float64
    except ``velocity``: ``lower`` (certified, :func:`accel_dual_bound`), ``upper`` (the error sum of an exactly
    feasible path), ``optimum`` (the solver's objective, between the two up to its tolerance) and ``velocity``
    ``[P, T, 2]`` (that feasible path's velocities; past the valid steps they hold the last one).
    """
    _check_problem("accel_tracking_bounds", p0, v0, desired, valid, v_max, a_f, dt)
    n, t_max = desired.shape[:2]
    p0, v0, desired = p0.double(), v0.double(), desired.double()
    a = a_f * dt
    lengths = valid.sum(-1).tolist()
    w_all = valid.double()
    optimum = torch.zeros(n, dtype=torch.float64)
    v_sol, lam, eta = (torch.zeros(n, t_max, 2, dtype=torch.float64) for _ in range(3))
    problems: dict[int, _Socp] = {}
    r_all = (desired - p0.unsqueeze(1)).numpy()
    for i, length in enumerate(lengths):
        h = _horizon(length, bucket, t_max)
        socp = problems.get(h) or problems.setdefault(h, _Socp(h))
        val, v_i, lam_i, eta_i = socp.solve(r_all[i, :h], v0[i].numpy(), w_all[i, :h].numpy(), v_max, a, dt)
        optimum[i] = val
        v_sol[i, :h], lam[i, :h], eta[i, :h] = (torch.from_numpy(np.asarray(x)) for x in (v_i, lam_i, eta_i))
        v_sol[i, h:] = v_sol[i, h - 1]
    velocity = feasible_velocities(v_sol, v0, v_max, a)
    errors = (p0.unsqueeze(1) + dt * velocity.cumsum(1) - desired).norm(dim=-1)
    return {"lower": accel_dual_bound(lam, eta, p0, v0, desired, valid, v_max, a, dt),
            "upper": (errors * w_all).sum(-1), "optimum": optimum, "velocity": velocity}


def receding_horizon_errors(p0: torch.Tensor, v0: torch.Tensor, desired: torch.Tensor, valid: torch.Tensor,
                            v_max: float, a_f: float, dt: float, horizon: int,
                            extrapolate: int = 0) -> dict[str, torch.Tensor]:
    """The error sums ``[P]`` (float64) of the closed-loop follower that previews the next ``horizon`` desired
    positions: at each step it solves ``E*_a``'s problem over that window from where it is (its position and last
    velocity), applies the first velocity through the actuator (:func:`feasible_velocities`) and repeats. Arguments
    as :func:`accel_tracking_bounds`'.

    ``extrapolate`` steps more carry the window's last desired velocity on (``d_{t+H-1} - d_{t+H-2}`` per step, zero
    velocity before the first step: the leader starts at rest), counted like the preview unless the preview already
    holds the episode's end: without them a short window ends at full speed toward its last point and overshoots
    past it. It bounds nothing: it is what a causal follower that knows the leader's plan ``horizon`` steps ahead
    reaches, from a one-step preview (the feed-forward's) up to the floor (a preview covering the episode gives the
    floor's sum, by the principle of optimality). One SOCP per follower and step (one compiled problem). Returns
    ``errors`` and ``velocity`` ``[P, T, 2]`` (past the valid steps: the last)."""
    _check_problem("receding_horizon_errors", p0, v0, desired, valid, v_max, a_f, dt)
    for name, value, lo in (("horizon", horizon, 1), ("extrapolate", extrapolate, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise ValueError(f"receding_horizon_errors: {name} must be an int >= {lo}, got {value!r}")
    n, t_max = desired.shape[:2]
    a, desired = a_f * dt, desired.double()
    pad = torch.cat((desired[:, :1], desired, desired[:, -1:].expand(n, horizon, 2)), 1)   # pad[:, k + 1] = d_k
    w_all = torch.cat((valid.double(), torch.zeros(n, horizon, dtype=torch.float64)), 1)
    ahead = torch.arange(1, extrapolate + 1, dtype=torch.float64)[:, None]
    socp = _Socp(horizon + extrapolate)
    errors, velocity = torch.zeros(n, dtype=torch.float64), torch.zeros(n, t_max, 2, dtype=torch.float64)
    for i in range(n):
        p, v = p0[i].double(), v0[i].double()
        for t in range(t_max):
            if w_all[i, t] == 0:
                velocity[i, t:] = v
                break
            seen, w = pad[i, t + 1:t + 1 + horizon], w_all[i, t:t + horizon]
            last, before = seen[-1], pad[i, t + horizon - 1]
            window = torch.cat((seen, last + ahead * (last - before)))
            w = torch.cat((w, w[-1].expand(extrapolate)))
            _, plan, _, _ = socp.solve((window - p).numpy(), v.numpy(), w.numpy(), v_max, a, dt)
            v = feasible_velocities(torch.from_numpy(np.asarray(plan[:1]))[None], v[None], v_max, a)[0, 0]
            p = p + dt * v
            velocity[i, t] = v
            errors[i] += (p - desired[i, t]).norm()
    return {"errors": errors, "velocity": velocity}
