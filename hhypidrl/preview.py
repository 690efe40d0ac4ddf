"""The preview follower law: each step, the best velocities over the leader's next planned slots, as batched tensors
(issue 19, ``ControlConfig.preview_horizon``).

A follower that knows where its slot will be over the next ``H`` steps (the leader's plan: the min-time leader is
deterministic; the env rolls it forward, :meth:`hhypidrl.envs.FormationEnv.leader_rollout`) solves, from where it is (``p_0``, its last
velocity ``v_{-1}``), the certified floor's problem (:mod:`hhypidrl.accel_floor`) over that window

    min_v  sum_{t=1..T} ||p_0 + dt sum_{k<t} v_k - d_t||    s.t.  ||v_k|| <= v_max,  ||v_k - v_{k-1}|| <= a_f dt,

and sends the first velocity; ``T = H + M``, the ``M`` steps past the preview carrying its last slot velocity on
(:func:`preview_window`), so a short window does not end at full speed toward its last point. It is the closed loop
of :func:`hhypidrl.accel_floor.receding_horizon_errors`, there solved one follower at a time with cvxpy; here every
follower of every world at once by ADMM (the alternating direction method of multipliers, Boyd et al. 2011: the
error, speed and acceleration split off, each with its closed-form proximal step, the linear system solved once per
horizon), a fixed number of iterations so a step costs the same every time. Its penalties were tuned on windows near
the slot (where the closed loop runs): there the first velocity is within about 1e-3 m/s of Clarabel's, in the env
the law's AvgPosErr within 0.5 mm of the cvxpy follower's (docs/acceleration.md). The actuator clips what an inexact
solution asks beyond ``a_f dt`` (:func:`hhypidrl.kinematics.limit_velocity_change`).
"""
from __future__ import annotations

import functools

import torch


def preview_window(ahead: torch.Tensor, now: torch.Tensor, extrapolate: int) -> torch.Tensor:
    """The desired positions ``[..., H + M, 2]`` the follower plans over: the previewed slots ``ahead [..., H, 2]``
    (after the next ``H`` steps), then ``M = extrapolate`` more carrying on the last step's displacement (the slot
    before the first previewed one is ``now [..., 2]``, where the slot is at this step)."""
    if extrapolate == 0:
        return ahead
    before = ahead[..., -2, :] if ahead.shape[-2] > 1 else now
    last = ahead[..., -1, :]
    steps = torch.arange(1, extrapolate + 1, dtype=ahead.dtype, device=ahead.device)[:, None]
    return torch.cat((ahead, last.unsqueeze(-2) + steps * (last - before).unsqueeze(-2)), -2)


@functools.lru_cache(maxsize=16)
def _operator(horizon: int, dt: float, rho: tuple[float, float, float], device: str, dtype: torch.dtype):
    """``G = W K W' P`` ``[3T, 3T]`` (computed in float64, then cast): ``W = [S; I; D]`` stacks the position map
    ``S = dt * lower-triangular ones`` (``p_t - p_0 = (S v)_t``), the identity and the difference ``D``
    (``(D v)_k = v_k - v_{k-1}``, ``v_{-1}`` moved to the offset), ``P`` the splits' penalties and
    ``K = (W' P W)^-1``: the x-update ``v = K W' P (o + z - u)`` seen through the splits, ``W v = G (o + z - u)``."""
    t = horizon
    eye = torch.eye(t, dtype=torch.float64)
    w = torch.cat((dt * torch.tril(torch.ones(t, t, dtype=torch.float64)), eye,
                   eye - torch.diag(torch.ones(t - 1, dtype=torch.float64), -1)))
    pen = torch.repeat_interleave(torch.tensor(rho, dtype=torch.float64), t)
    return (w @ torch.linalg.solve(w.T @ (pen[:, None] * w), w.T * pen)).to(device=device, dtype=dtype)


def preview_plan(p0: torch.Tensor, v0: torch.Tensor, desired: torch.Tensor, v_max: float, a_f: float, dt: float,
                 iters: int = 200, rho: tuple[float, float, float] = (100.0, 1.0, 10.0),
                 relax: float = 1.6) -> torch.Tensor:
    """Velocities ``[..., T, 2]`` that approximately solve the module's problem for positions ``p0``, last velocities
    ``v0 [..., 2]`` and desired positions ``desired [..., T, 2]`` (batch dimensions broadcast), after ``iters`` ADMM
    iterations (penalties ``rho`` of the error, speed and acceleration splits, over-relaxation ``relax``).

    The splits of every problem are stacked as ``[3T, P, 2]`` so an iteration is one matrix product and three
    closed-form proximal steps. The returned velocities are the speed split, so ``||v_k|| <= v_max`` holds exactly and
    the acceleration limit up to the solver's residual.
    """
    shape = torch.broadcast_shapes(p0.shape[:-1], v0.shape[:-1], desired.shape[:-2])
    t = desired.shape[-2]
    g = _operator(t, float(dt), tuple(map(float, rho)), str(desired.device), desired.dtype)
    r = (desired - p0.unsqueeze(-2)).expand(*shape, t, 2).reshape(-1, t, 2).transpose(0, 1)   # [T, P, 2]
    c = torch.zeros_like(r)
    c[0] = v0.expand(*shape, 2).reshape(-1, 2)
    o = torch.cat((r, torch.zeros_like(r), c))                  # W v - o = (S v - r, v, D v - c)
    go = ((g @ o.view(3 * t, -1)).view_as(o) - o).view(3 * t, -1)
    # the three proximal steps as one: x * (offset + sign * radius / max(|x|, radius)) on each 2-vector is the
    # error's block soft-threshold (1 - thr / max(|x|, thr), thr = 1 / rho_e) and the balls' projections
    size = torch.tensor([1.0 / rho[0], v_max, a_f * dt], dtype=o.dtype, device=o.device)
    radius = size.repeat_interleave(t)[:, None, None]
    offset = torch.tensor([1.0, 0.0, 0.0], dtype=o.dtype, device=o.device).repeat_interleave(t)[:, None, None]
    sign = 1 - 2 * offset
    z, u = torch.zeros_like(o), torch.zeros_like(o)
    for _ in range(iters):
        ax = torch.addmm(go, g, (z - u).view(3 * t, -1)).view_as(o)
        x = torch.lerp(z, ax, relax) + u                        # over-relaxed split plus its scaled dual
        z = x * (offset + sign * (radius / torch.maximum(x.norm(dim=-1, keepdim=True), radius)))
        u = x - z
    return z[t:2 * t].transpose(0, 1).reshape(*shape, t, 2)
