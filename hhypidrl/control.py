"""The HM-DRL formation control law as pure batched tensor functions (SPEC §5, paper §IV-B).

``v_local = v_ff + v_pd + v_rl`` is summed in the leader frame ``O_L`` and then rotated into
``O_W`` and saturated, once, in :func:`command_velocity`. Shapes: ``B`` worlds, ``N`` followers;
leader quantities ``[B]``, offsets ``[N, 2]`` (or ``[B, N, 2]``: a formation per world), follower quantities
``[B, N, 2]``.
"""
from __future__ import annotations

import torch

from .config import ControlConfig, FollowerConfig
from .geometry import rotate, world_to_local, wrap_angle
from .kinematics import saturate_follower_velocity


def leader_angular_velocity(theta: torch.Tensor, theta_prev: torch.Tensor, dt: float) -> torch.Tensor:
    """Paper eq. for ``omega_L``: ``wrap(theta_t - theta_{t-1}) / dt`` ``[B]``."""
    return wrap_angle(theta - theta_prev) / dt


def leader_angular_acceleration(omega: torch.Tensor, omega_prev: torch.Tensor, dt: float) -> torch.Tensor:
    """``alpha_t = (omega_t - omega_{t-1}) / dt`` ``[B]``."""
    return (omega - omega_prev) / dt


def _perp(offsets: torch.Tensor) -> torch.Tensor:
    """``J r = [-Y, X]`` for ``offsets [..., 2]``: the direction a slot moves when the leader turns left."""
    return torch.stack((-offsets[..., 1], offsets[..., 0]), dim=-1)


def ff_linear(v: torch.Tensor, n: int) -> torch.Tensor:
    """``v_lin = R(theta)^T [v cos theta, v sin theta] = [v, 0]``: ``v [B]`` -> ``[B, n, 2]``."""
    return torch.stack((v, torch.zeros_like(v)), dim=-1).unsqueeze(-2).expand(*v.shape, n, 2)


def ff_tangential(omega: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``v_tan = omega [-Y, X]``: ``omega [B]``, ``offsets [N, 2]`` -> ``[B, N, 2]``."""
    return omega[..., None, None] * _perp(offsets.to(omega))


def ff_centripetal(omega: torch.Tensor, offsets: torch.Tensor, dt: float, signs: str = "derived",
                   scale: float = 0.5) -> torch.Tensor:
    """Centripetal term ``[B, N, 2]``.

    ``derived``: ``-c omega^2 [X, Y] dt`` (the chord of a step of constant velocity toward a slot
    on a circle gives ``c = 1/2``); ``paper``: the printed ``c omega^2 [-X, +Y] dt``.
    """
    r = offsets.to(omega)
    sign = torch.tensor([-1.0, -1.0] if signs == "derived" else [-1.0, 1.0], dtype=r.dtype, device=r.device)
    return scale * dt * (omega ** 2)[..., None, None] * sign * r


def ff_euler(alpha: torch.Tensor, offsets: torch.Tensor, dt: float, signs: str = "derived") -> torch.Tensor:
    """Euler term ``[B, N, 2]``: ``derived`` ``alpha [-Y, X] dt``; ``paper`` the printed ``alpha [Y, -X] dt``."""
    sign = 1.0 if signs == "derived" else -1.0
    return sign * dt * alpha[..., None, None] * _perp(offsets.to(alpha))


def feedforward_terms(v: torch.Tensor, omega: torch.Tensor, alpha: torch.Tensor, offsets: torch.Tensor,
                      dt: float, cfg: ControlConfig) -> dict[str, torch.Tensor]:
    """The four feed-forward terms ``lin, tan, cen, euler``, each ``[B, N, 2]`` in ``O_L``."""
    n = offsets.shape[-2]
    return {
        "lin": ff_linear(v, n),
        "tan": ff_tangential(omega, offsets),
        "cen": ff_centripetal(omega, offsets, dt, cfg.ff_signs, cfg.ff_centripetal_scale),
        "euler": ff_euler(alpha, offsets, dt, cfg.ff_signs),
    }


def feedforward_velocity(v: torch.Tensor, omega: torch.Tensor, alpha: torch.Tensor, offsets: torch.Tensor,
                         dt: float, cfg: ControlConfig) -> torch.Tensor:
    """``v_ff = v_lin + v_tan + v_cen + v_euler`` ``[B, N, 2]`` in ``O_L``."""
    return sum(feedforward_terms(v, omega, alpha, offsets, dt, cfg).values())


def feedforward_intent(v_next: torch.Tensor, omega_next: torch.Tensor, offsets: torch.Tensor,
                       dt: float) -> torch.Tensor:
    """Feed-forward from the leader's intent ``[B, N, 2]`` in ``O_L``: the slot's displacement over the coming
    step divided by ``dt``, exact for the leader's Euler step (``ControlConfig.ff_source = "intent"``).

    ``v_next, omega_next [B]`` are the speed and yaw rate the leader's action of this step gives it
    (``v_{t+1}``, ``v_{t+1} tan(phi_{t+1}) / L_d``). The leader moves ``v_next dt`` along its heading at ``t``
    and turns by ``omega_next dt``, so the slot moves ``v_next dt e_x + (R(omega_next dt) - I) r``:
    ``v_ff = v_next e_x + (sin(w dt) J r + (cos(w dt) - 1) r) / dt``. To second order in ``w dt`` this is
    ``v_lin + v_tan + v_cen`` with ``c = 1/2`` and no Euler term (``omega`` is the step's own; it does not lag).
    """
    r = offsets.to(omega_next)
    wdt = (omega_next * dt)[..., None, None]
    turn = (torch.sin(wdt) * _perp(r) + (torch.cos(wdt) - 1.0) * r) / dt
    return ff_linear(v_next, r.shape[-2]) + turn


def position_error_local(p_follower: torch.Tensor, p_desired: torch.Tensor, leader_theta: torch.Tensor) -> torch.Tensor:
    """``e = P_offset - P_actual`` in ``O_L``: world positions ``[B, N, 2]``, ``leader_theta [B]`` -> ``[B, N, 2]``."""
    return world_to_local(p_desired - p_follower, leader_theta.unsqueeze(-1))


def error_rate(e: torch.Tensor, e_prev: torch.Tensor, rate_prev: torch.Tensor, dt: float,
               cfg: ControlConfig) -> torch.Tensor:
    """Derivative estimate ``e_dot [B, N, 2]``.

    ``raw``: ``(e_t - e_{t-1}) / dt`` (paper). ``filtered``: that difference through a first-order
    low-pass of time constant ``T_f`` (backward Euler): ``d_t = b d_{t-1} + (1 - b) raw``,
    ``b = T_f / (T_f + dt)``.
    """
    raw = (e - e_prev) / dt
    if cfg.derivative == "raw":
        return raw
    b = cfg.filter_tau / (cfg.filter_tau + dt)
    return b * rate_prev + (1.0 - b) * raw


def pd_velocity(e: torch.Tensor, e_rate: torch.Tensor, kp: float, kd: float) -> torch.Tensor:
    """Paper PD law ``v_pd = K_p e + K_d e_dot`` ``[B, N, 2]``."""
    return kp * e + kd * e_rate


#: named PD gains ``(K_p, K_d)`` as a function of the step ``dt``: the paper's (SPEC §3), and deadbeat
GAINS = {"paper": lambda dt: (5.0, 1.5), "deadbeat": lambda dt: (1.0 / dt, 0.0)}


def gain_fields(name: str, dt: float) -> dict:
    """The ``ControlConfig`` fields ``{"kp", "kd"}`` of the named gains :data:`GAINS` at step ``dt``."""
    kp, kd = GAINS[name](dt)
    return {"kp": kp, "kd": kd}


def gains_name(kp: float, kd: float, dt: float) -> str | None:
    """The name in :data:`GAINS` of ``(kp, kd)`` at step ``dt``, or ``None`` for gains of no name."""
    return next((name for name, gains in GAINS.items() if (kp, kd) == gains(dt)), None)


def deadbeat_gains(dt: float) -> tuple[float, float]:
    """``K_p = 1 / dt``, ``K_d = 0``: the proportional law of a velocity-commanded point that lands on its slot in one
    step, ``e_{t+1} = (1 - dt K_p) e_t = 0`` (the error row of :func:`pd_closed_loop_matrix` is zero), as far as the
    speed limit allows; no derivative, so no noise is differentiated (docs/gains.md)."""
    return GAINS["deadbeat"](dt)


def sqrt_feedback(e: torch.Tensor, kp: float, accel: torch.Tensor | float, dt: float) -> torch.Tensor:
    """The square-root controller (ArduPilot AP_Math/control.cpp ``sqrt_controller``) on the error ``e [..., 2]``:
    speed ``K_p |e|`` toward the slot within ``|e| <= a / K_p^2`` and ``sqrt(2 a (|e| - a / (2 K_p^2)))`` beyond
    (the same value and slope where they meet), never more than ``|e| / dt`` (no overshoot in one step). A point that
    brakes at ``a`` [m/s^2] (``accel``: a float or ``[..., 1]``) from that speed stops on the slot."""
    dist = e.norm(dim=-1, keepdim=True)
    a = torch.as_tensor(accel, dtype=e.dtype, device=e.device).clamp_min(1e-9)
    linear = a / kp ** 2
    speed = torch.where(dist <= linear, kp * dist, torch.sqrt((2 * a * (dist - 0.5 * linear)).clamp_min(0.0)))
    speed = torch.minimum(speed, dist / dt)
    return e * (speed / dist.clamp_min(1e-12))


def previous_slot_velocity(v: torch.Tensor, omega: torch.Tensor, offsets: torch.Tensor, dt: float) -> torch.Tensor:
    """Each slot's velocity over the leader's last step ``[B, N, 2]`` in ``O_L`` at ``t``: the step from heading
    ``theta - omega dt`` at speed ``v`` and yaw rate ``omega`` (the current ones, ``[B]``), i.e. the intent
    feed-forward of that step, :func:`feedforward_intent`, turned by ``-omega dt``."""
    u = feedforward_intent(v, omega, offsets, dt)
    return rotate(u, -(omega * dt).unsqueeze(-1))


def residual_velocity(action: torch.Tensor, a_scaling: float) -> torch.Tensor:
    """RL residual ``v_rl = a_scaling * a``, ``a [B, N, 2]`` in ``[-1, 1]^2`` (clipped here), in ``O_L``."""
    return a_scaling * action.clamp(-1.0, 1.0)


def command_velocity(v_ff: torch.Tensor, v_pd: torch.Tensor, v_rl: torch.Tensor, leader_theta: torch.Tensor,
                     control: ControlConfig, follower: FollowerConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Compose the enabled parts in ``O_L``, rotate to ``O_W`` and saturate: the one place this happens.

    Returns ``(v_world [B, N, 2], v_local [B, N, 2])``; ``v_local`` is the unsaturated sum.
    """
    v_local = torch.zeros_like(v_ff)
    if control.use_ff:
        v_local = v_local + v_ff
    if control.use_pd:
        v_local = v_local + v_pd
    if control.use_rl:
        v_local = v_local + v_rl
    v_world = rotate(v_local, leader_theta.unsqueeze(-1))
    return saturate_follower_velocity(v_world, follower), v_local


def hm_drl_command(*, error: torch.Tensor, error_rate: torch.Tensor, leader_theta: torch.Tensor,
                   leader_v: torch.Tensor, omega: torch.Tensor, alpha: torch.Tensor, offsets: torch.Tensor,
                   action: torch.Tensor, dt: float, control: ControlConfig, follower: FollowerConfig,
                   leader_v_next: torch.Tensor | None = None, omega_next: torch.Tensor | None = None,
                   preview: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The full HM-DRL law for one step from the state at ``t`` (SPEC §5).

    ``error``/``error_rate [B, N, 2]`` are ``e_t`` and its derivative estimate in ``O_L``, leader
    values ``[B]``, ``action [B, N, 2]``. With ``control.ff_source = "intent"`` the feed-forward is
    :func:`feedforward_intent` of ``leader_v_next, omega_next [B]`` (required then) instead of the paper's
    four terms of ``v_t, omega_t, alpha_t``. With ``control.feedback = "sqrt"`` the PD is replaced by the
    square-root feedback of :func:`sqrt_law`; with ``control.preview_horizon > 0`` both by the preview law's velocity
    ``preview [B, N, 2]`` (world frame, required then; :func:`preview_law`). Returns ``v_world`` (the
    saturated command), ``v_local`` (the unsaturated sum), and the parts ``v_ff``, ``v_pd`` (the feedback),
    ``v_rl``, all ``[B, N, 2]``.
    """
    if control.preview_horizon:
        if preview is None:
            raise ValueError("ControlConfig.preview_horizon > 0 needs preview (the preview law's velocity)")
        return preview_law(preview=preview, action=action, leader_theta=leader_theta, control=control,
                           follower=follower)
    if control.ff_source == "intent":
        if leader_v_next is None or omega_next is None:
            raise ValueError("ControlConfig.ff_source = 'intent' needs leader_v_next and omega_next "
                             "(the leader's commanded step)")
        v_ff = feedforward_intent(leader_v_next, omega_next, offsets, dt)
    else:
        v_ff = feedforward_velocity(leader_v, omega, alpha, offsets, dt, control)
    v_rl = residual_velocity(action, control.a_scaling)
    if control.feedback == "sqrt":
        return sqrt_law(error=error, v_ff=v_ff, v_rl=v_rl, leader_theta=leader_theta, leader_v=leader_v, omega=omega,
                        offsets=offsets, dt=dt, control=control, follower=follower)
    v_pd = pd_velocity(error, error_rate, control.kp, control.kd)
    v_world, v_local = command_velocity(v_ff, v_pd, v_rl, leader_theta, control, follower)
    return {"v_world": v_world, "v_local": v_local, "v_ff": v_ff, "v_pd": v_pd, "v_rl": v_rl}


def sqrt_law(*, error, v_ff, v_rl, leader_theta, leader_v, omega, offsets, dt: float, control: ControlConfig,
             follower: FollowerConfig) -> dict[str, torch.Tensor]:
    """The follower law for a finite acceleration ``a_f`` (SPEC §13, ``control.feedback = "sqrt"``):
    ``v = v_ff + sqrt_feedback(e) + v_rl``, the actuator limiting its change to ``a_f dt``.

    The square-root feedback brakes toward the slot at ``a_fb = max(brake_share (a_f - |dv_ff| / dt),
    brake_floor a_f)``: what the feed-forward's own change ``dv_ff`` (this step's slot velocity against the last
    step's, :func:`previous_slot_velocity`) leaves of ``a_f``, and never less than ``brake_floor a_f`` (a braking curve
    that collapses whenever the leader manoeuvres leaves the follower behind: measured, docs/acceleration.md).
    A parked leader leaves the whole ``a_f``: a 1 m offset then closes within 10 % of the bang-bang time. Parts
    switched off in ``control`` are left out as in :func:`command_velocity`.
    """
    a_f = control.law_accel if control.law_accel > 0 else follower.max_accel
    theta = leader_theta.unsqueeze(-1)
    zero = torch.zeros_like(v_ff)
    ff = v_ff if control.use_ff else zero
    dv_ff = ff - previous_slot_velocity(leader_v, omega, offsets, dt) if control.use_ff else zero
    left = (a_f - dv_ff.norm(dim=-1, keepdim=True) / dt).clamp_min(0.0)
    a_fb = torch.clamp(control.brake_share * left, min=control.brake_floor * a_f)
    v_fb = sqrt_feedback(error, control.kp, a_fb, dt) if control.use_pd else zero
    v_local = ff + v_fb + (v_rl if control.use_rl else zero)
    v_world = saturate_follower_velocity(rotate(v_local, theta), follower)
    return {"v_world": v_world, "v_local": v_local, "v_ff": v_ff, "v_pd": v_fb, "v_rl": v_rl}


def preview_law(*, preview, action, leader_theta, control: ControlConfig,
                follower: FollowerConfig) -> dict[str, torch.Tensor]:
    """``v = v_preview + v_rl`` (``control.preview_horizon > 0``): the preview law's velocity ``preview [B, N, 2]``
    (world frame, :func:`hhypidrl.preview.preview_plan`'s first step) in place of the feed-forward and feedback, the
    residual on top in ``O_L``, saturated once. ``v_ff`` is the preview velocity in ``O_L``, ``v_pd`` zero."""
    theta = leader_theta.unsqueeze(-1)
    v_ff = world_to_local(preview, theta)
    v_rl = residual_velocity(action, control.a_scaling)
    v_local = v_ff + v_rl if control.use_rl else v_ff
    v_world = saturate_follower_velocity(rotate(v_local, theta), follower)
    return {"v_world": v_world, "v_local": v_local, "v_ff": v_ff, "v_pd": torch.zeros_like(v_ff), "v_rl": v_rl}


def pd_closed_loop_matrix(kp: float, kd: float, dt: float, derivative: str = "filtered",
                          filter_tau: float = 0.1) -> torch.Tensor:
    """Closed-loop matrix ``[3, 3]`` of one error axis of a velocity-commanded point under PD alone.

    State ``(e_t, e_{t-1}, d_{t-1})`` with ``e_{t+1} = e_t - dt (K_p e_t + K_d d_t)`` and ``d_t``
    from :func:`error_rate` (``b = 0`` for ``raw``). The loop is stable iff the spectral radius < 1.
    """
    b = 0.0 if derivative == "raw" else filter_tau / (filter_tau + dt)
    g = (1.0 - b) / dt
    d_row = torch.tensor([g, -g, b], dtype=torch.float64)
    e_row = torch.tensor([1.0 - dt * kp, 0.0, 0.0], dtype=torch.float64) - dt * kd * d_row
    return torch.stack((e_row, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), d_row))
