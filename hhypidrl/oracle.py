"""How well *any* controller could track a desired path under a speed limit: certified bounds.

A follower whose world velocity is limited to ``v_max`` (``FollowerConfig.saturation = "speed"``, nominal
conditions) moves at most ``r = v_max dt`` per step: ``p_t = p_0 + sum_{k<t} u_k`` with ``||u_k|| <= r``.
Its desired position ``d_t`` depends only on the leader. The least possible error sum

    E* = min_u  sum_{t=1..T} ||p_t - d_t||    subject to ||u_k|| <= r

is a convex problem; knowing the whole future path (an oracle) and ignoring collisions only make it easier,
so ``E*`` bounds every controller from below: feed-forward, PD, a learned residual, anything.

Both sides are computed. Any feasible ``u`` gives an upper bound. Any ``lambda_t`` with ``||lambda_t|| <= 1``
gives a lower bound through the dual:

    E* >= g(lambda) = sum_t lambda_t . (p_0 - d_t) - r sum_k ||Lambda_k||,   Lambda_k = sum_{t>k} lambda_t

since ``||x|| >= lambda . x`` and ``min_{||u||<=r} u . Lambda = -r ||Lambda||``. The gap between the two
says how far the optimisation got; the lower bound holds whatever the gap.
"""
from __future__ import annotations

import torch

from .control import error_rate, hm_drl_command, position_error_local


def _errors(u: torch.Tensor, p0: torch.Tensor, desired: torch.Tensor) -> torch.Tensor:
    """``||p_t - d_t||`` for ``t = 1..T`` (``[P, T]``) from the steps ``u [P, T, 2]``."""
    return (p0.unsqueeze(1) + u.cumsum(1) - desired).norm(dim=-1)


def _project(x: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Each 2-vector of ``x`` into the ball of its ``radius`` (broadcast)."""
    n = x.norm(dim=-1, keepdim=True)
    return x * (radius / n.clamp_min(1e-12)).clamp(max=1.0)


def greedy_pursuit(p0: torch.Tensor, desired: torch.Tensor, step: float) -> torch.Tensor:
    """Steps ``u [P, T, 2]`` of the tracker that moves straight at ``d_t`` as far as the limit allows."""
    p, steps = p0.clone(), []
    for t in range(desired.shape[1]):
        u = _project(desired[:, t] - p, torch.as_tensor(step, dtype=p.dtype))
        p = p + u
        steps.append(u)
    return torch.stack(steps, 1)


def dual_bound(lam: torch.Tensor, p0: torch.Tensor, desired: torch.Tensor, valid: torch.Tensor,
               step: float) -> torch.Tensor:
    """``g(lambda)`` per problem (``[P]``); ``lam [P, T, 2]`` is projected onto the unit balls first and zeroed
    where ``valid [P, T]`` is false, so any input gives a valid lower bound."""
    lam = _project(lam, torch.ones((), dtype=lam.dtype)) * valid.unsqueeze(-1)
    tail = lam.flip(1).cumsum(1).flip(1)            # Lambda_{k} = sum_{t >= k+1} lam_t, k = 0..T-1
    return (lam * (p0.unsqueeze(1) - desired)).sum((-1, -2)) - step * tail.norm(dim=-1).sum(-1)


def feasible_steps(positions: torch.Tensor, p0: torch.Tensor, step: float) -> torch.Tensor:
    """Steps ``u [P, T, 2]`` that follow ``positions`` as closely as the limit allows, step by step
    (makes a nearly feasible path feasible)."""
    p, steps = p0.clone(), []
    radius = torch.as_tensor(step, dtype=p.dtype)
    for t in range(positions.shape[1]):
        u = _project(positions[:, t] - p, radius)
        p = p + u
        steps.append(u)
    return torch.stack(steps, 1)


def tracking_bounds(p0: torch.Tensor, desired: torch.Tensor, valid: torch.Tensor, step: float,
                    iters: int = 4000) -> dict[str, torch.Tensor]:
    """Lower and upper bounds on ``E*`` (per problem ``[P]``) for start ``p0 [P, 2]``, desired path
    ``desired [P, T, 2]`` (position after step ``t``), steps that count ``valid [P, T]`` and limit ``step = r``.

    Solved by the primal-dual hybrid gradient method (Chambolle & Pock 2011) on positions ``p`` and
    multipliers ``y`` of the step constraints; ``lambda = -K^T y`` (``K`` the step operator) is the dual
    point scored by :func:`dual_bound`, and the iterate made feasible by :func:`feasible_steps` the primal
    one. Returns ``lower``, ``upper`` and ``greedy`` (the error sum of :func:`greedy_pursuit`), all ``[P]``.
    """
    if step <= 0:
        raise ValueError(f"tracking_bounds: step must be > 0, got {step}")
    if desired.shape[:2] != valid.shape or p0.shape != (desired.shape[0], 2):
        raise ValueError(f"tracking_bounds: shapes p0 {tuple(p0.shape)}, desired {tuple(desired.shape)}, "
                         f"valid {tuple(valid.shape)} do not match ([P, 2], [P, T, 2], [P, T])")
    p0, desired = p0.double(), desired.double()
    w = valid.double().unsqueeze(-1)
    radius = torch.as_tensor(step, dtype=torch.float64)
    score = lambda u: (_errors(u, p0, desired) * w[..., 0]).sum(-1)  # noqa: E731
    u0 = greedy_pursuit(p0, desired, step)
    greedy = score(u0)
    p = p0.unsqueeze(1) + u0.cumsum(1)
    p_bar, y = p.clone(), torch.zeros_like(p)
    tau = sigma = 0.49                                # tau sigma ||K||^2 < 1 with ||K|| <= 2
    zero = torch.zeros_like(p[:, :1])
    for _ in range(iters):
        z = y + sigma * (p_bar - torch.cat((p0.unsqueeze(1), p_bar[:, :-1]), 1))
        y = z - sigma * _project(z / sigma, radius)
        q = p - tau * (y - torch.cat((y[:, 1:], zero), 1))
        x = q - desired
        p_new = desired + x * (1 - tau * w / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp_min(0.0)
        p_bar, p = 2 * p_new - p, p_new
    lam = -(y - torch.cat((y[:, 1:], zero), 1))
    lower = dual_bound(lam, p0, desired, valid, step)
    upper = torch.minimum(greedy, score(feasible_steps(p, p0, step)))
    return {"lower": lower, "upper": upper, "greedy": greedy}


def simulate_hybrid_followers(action: torch.Tensor, start: dict, leader: dict, offsets: torch.Tensor,
                              dt: float, control, follower) -> torch.Tensor:
    """Follower positions ``[E, T, N, 2]`` after each step under FF + PD + the residual ``action [E, T, N, 2]``
    (in ``[-1, 1]``), nominal conditions: the env's own pure functions, step by step, differentiable.

    ``start``: ``position, error, error_rate`` at reset (``[E, N, 2]``). ``leader``: per step ``t = 0..T-1`` the
    state the command is computed from, ``theta, v, omega, alpha`` (``[E, T]``), and after the step the
    desired positions ``desired [E, T, N, 2]`` and heading ``theta_next [E, T]``; with the intent feed-forward
    (``control.ff_source = "intent"``) also the commanded ``v_next, omega_next [E, T]``.
    """
    p, e, rate = start["position"], start["error"], start["error_rate"]
    out = []
    for t in range(action.shape[1]):
        cmd = hm_drl_command(error=e, error_rate=rate, leader_theta=leader["theta"][:, t], leader_v=leader["v"][:, t],
                             omega=leader["omega"][:, t], alpha=leader["alpha"][:, t], offsets=offsets,
                             action=action[:, t], dt=dt, control=control, follower=follower,
                             leader_v_next=leader["v_next"][:, t] if "v_next" in leader else None,
                             omega_next=leader["omega_next"][:, t] if "omega_next" in leader else None)
        p = p + cmd["v_world"] * dt
        e_next = position_error_local(p, leader["desired"][:, t], leader["theta_next"][:, t])
        rate = error_rate(e_next, e, rate, dt, control)
        e = e_next
        out.append(p)
    return torch.stack(out, 1)


def plan_residual(start: dict, leader: dict, valid: torch.Tensor, offsets: torch.Tensor, dt: float, control,
                  follower, iters: int = 300, lr: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """An open-loop residual sequence that knows the whole leader path: ``a = tanh(z)`` optimised by Adam
    through :func:`simulate_hybrid_followers` to minimise each episode's AvgPosErr (``valid [E, T]``).

    Any sequence is one a residual with this authority could output, so the result is an *achievable*
    AvgPosErr (an upper bound on the best), not a floor. Returns the actions ``[E, T, N, 2]`` and the
    per-episode AvgPosErr ``[E]`` they reach in the simulation.
    """
    e_, t_, n, _ = leader["desired"].shape
    z = torch.zeros(e_, t_, n, 2, dtype=leader["desired"].dtype, requires_grad=True)
    opt = torch.optim.Adam([z], lr=lr)
    w = valid.to(z.dtype)
    steps = w.sum(-1)
    best, best_a = None, None
    for _ in range(iters + 1):
        a = torch.tanh(z)
        err = (simulate_hybrid_followers(a, start, leader, offsets, dt, control, follower)
               - leader["desired"]).norm(dim=-1).mean(-1)
        per_episode = (err * w).sum(-1) / steps
        pe = per_episode.detach()
        if best is None:
            best, best_a = pe.clone(), a.detach().clone()
        else:
            keep = pe < best
            best = torch.where(keep, pe, best)
            best_a = torch.where(keep.view(-1, 1, 1, 1), a.detach(), best_a)
        opt.zero_grad()
        per_episode.sum().backward()
        opt.step()
    return best_a, best
