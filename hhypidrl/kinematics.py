"""Robot kinematics as pure batched tensor functions (SPEC §2, §3; paper eq. 1, 2).

All functions take and return tensors with leading batch dimensions and know nothing of TorchRL.
"""
from __future__ import annotations

import math

import torch

from .geometry import wrap_angle


def yaw_rate(v: torch.Tensor, phi: torch.Tensor, wheelbase: float) -> torch.Tensor:
    """The leader's yaw rate ``theta_dot = v tan(phi) / L_d`` (paper eq. 1)."""
    return v * torch.tan(phi) / wheelbase


def ackermann_derivative(theta: torch.Tensor, v: torch.Tensor, phi: torch.Tensor,
                         wheelbase: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Paper eq. 1: ``(x_dot, y_dot, theta_dot) = (v cos theta, v sin theta, v tan(phi) / L_d)``."""
    return v * torch.cos(theta), v * torch.sin(theta), yaw_rate(v, phi, wheelbase)


def next_speed_and_steer(v: torch.Tensor, phi: torch.Tensor, accel_cmd: torch.Tensor, steer_cmd: torch.Tensor, *,
                         dt: float, max_speed: float, max_accel: float, max_steer: float,
                         max_steer_rate: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The speed and steering angle one step gives the leader (SPEC §2): ``v`` changed by the clipped command and
    clamped to ``[0, v_max]``, ``phi`` moved toward ``steer_cmd * phi_max`` by at most ``max_steer_rate * dt``."""
    accel_cmd = accel_cmd.clamp(-1.0, 1.0)
    steer_cmd = steer_cmd.clamp(-1.0, 1.0)
    v_new = (v + accel_cmd * max_accel * dt).clamp(0.0, max_speed)
    max_dphi = max_steer_rate * dt
    phi_new = phi + (steer_cmd * max_steer - phi).clamp(-max_dphi, max_dphi)
    return v_new, phi_new.clamp(-max_steer, max_steer)


def ackermann_step(x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor, v: torch.Tensor,
                   phi: torch.Tensor, accel_cmd: torch.Tensor, steer_cmd: torch.Tensor, *,
                   dt: float, wheelbase: float, max_speed: float, max_accel: float,
                   max_steer: float, max_steer_rate: float) -> tuple[torch.Tensor, ...]:
    """One Euler step of the leader (SPEC §2), all tensors ``[B]``.

    ``accel_cmd, steer_cmd`` are the normalised action in ``[-1, 1]`` (clipped here). Order: ``v``
    is updated and clamped to ``[0, v_max]``; ``phi`` moves toward ``steer_cmd * phi_max`` by at
    most ``max_steer_rate * dt``; then the pose is integrated with the *new* ``v, phi``; ``theta``
    is wrapped to ``[-pi, pi)``. Returns ``(x, y, theta, v, phi)``.
    """
    v_new, phi_new = next_speed_and_steer(v, phi, accel_cmd, steer_cmd, dt=dt, max_speed=max_speed,
                                          max_accel=max_accel, max_steer=max_steer, max_steer_rate=max_steer_rate)
    x_dot, y_dot, theta_dot = ackermann_derivative(theta, v_new, phi_new, wheelbase)
    return (x + x_dot * dt, y + y_dot * dt, wrap_angle(theta + theta_dot * dt), v_new, phi_new)


def turning_radius(phi: torch.Tensor, wheelbase: float) -> torch.Tensor:
    """Radius ``L_d / tan(phi)`` of the circle driven at constant steering ``phi`` (inf for 0)."""
    return wheelbase / torch.tan(phi)


def saturate_speed(vel: torch.Tensor, max_speed: float) -> torch.Tensor:
    """Scale velocities ``[..., 2]`` whose norm exceeds ``max_speed`` down to it, keeping direction."""
    speed = vel.norm(dim=-1, keepdim=True)
    return vel * torch.clamp(max_speed / speed.clamp_min(1e-12), max=1.0)


def limit_velocity_change(v_prev: torch.Tensor, v_target: torch.Tensor, max_change: float) -> torch.Tensor:
    """The actuator's acceleration limit (SPEC §13): ``v_prev + clip(v_target - v_prev, |.| <= max_change)`` for
    velocities ``[..., 2]``, ``max_change = a_f dt`` [m/s]. Both inside a speed ball keeps the result inside it."""
    dv = v_target - v_prev
    n = dv.norm(dim=-1, keepdim=True)
    return v_prev + dv * torch.clamp(max_change / n.clamp_min(1e-12), max=1.0)


def omni_step(pos: torch.Tensor, vel: torch.Tensor, dt: float) -> torch.Tensor:
    """Paper eq. 2: ``P_{t+dt} = P_t + V_t dt`` for positions/velocities ``[..., 2]``."""
    return pos + vel * dt


WHEEL_ANGLES = (0.0, 2 * math.pi / 3, 4 * math.pi / 3)


def omni_wheel_matrix(wheel_to_centre: float, wheel_radius: float,
                      wheel_angles: tuple[float, ...] = WHEEL_ANGLES) -> torch.Tensor:
    """Inverse kinematics ``[n_wheels, 3]``: body twist ``(vx, vy, w)`` -> wheel angular speeds [rad/s].

    Wheel k sits at angle ``a_k`` on the body circle and drives tangentially:
    ``omega_k = (-sin(a_k) vx + cos(a_k) vy + L w) / r``.
    """
    rows = [[-math.sin(a), math.cos(a), wheel_to_centre] for a in wheel_angles]
    return torch.tensor(rows, dtype=torch.float32) / wheel_radius


def saturate_wheels(vel_body: torch.Tensor, max_wheel_speed: float, wheel_matrix: torch.Tensor) -> torch.Tensor:
    """Scale body velocities ``[..., 2]`` (no spin) so that no wheel exceeds ``max_wheel_speed`` [rad/s]."""
    twist = torch.cat((vel_body, torch.zeros_like(vel_body[..., :1])), dim=-1)
    wheels = twist @ wheel_matrix.to(vel_body).T
    peak = wheels.abs().amax(dim=-1, keepdim=True)
    return vel_body * torch.clamp(max_wheel_speed / peak.clamp_min(1e-12), max=1.0)


def saturate_follower_velocity(vel_world: torch.Tensor, follower) -> torch.Tensor:
    """Saturate follower commands ``[..., 2]`` per ``follower.saturation`` (a ``FollowerConfig``).

    ``speed``: scale to ``max_speed`` keeping direction. ``wheels``: the followers do not rotate,
    so the body frame is the world frame; scale so no wheel exceeds ``max_wheel_speed``.
    """
    if follower.saturation == "speed":
        return saturate_speed(vel_world, follower.max_speed)
    matrix = omni_wheel_matrix(follower.wheel_to_centre, follower.wheel_radius)
    return saturate_wheels(vel_world, follower.max_wheel_speed, matrix)
