"""The disturbance suite as pure batched tensor functions (SPEC §9; docs/disturbances.md).

Follower actuation, per step: the saturated command ``v_cmd`` is scaled by the follower's gain
factor, passed through a first-order lag, and the world-frame drift and Gaussian noise are added:
``v_motor' = v_motor + a (g v_cmd - v_motor)``, ``a = 1 - exp(-dt / tau)`` (exact for a command held
over the step), with a finite acceleration (``FollowerConfig.max_accel``) the motor's change limited to
``a_f dt``, ``v = v_motor' + w + n``, then ``P' = P + v dt`` (paper eq. 2).

Leader sensing: the followers see the leader message ``(x, y, theta, v)`` of ``k`` steps ago plus
Gaussian noise, and form ``omega, alpha, dv/dt`` from consecutive sensed messages by the backward
differences of SPEC §5. Shapes: ``B`` worlds, ``N`` followers.
"""
from __future__ import annotations

import math

import torch

from .control import leader_angular_acceleration, leader_angular_velocity
from .geometry import wrap_angle
from .kinematics import limit_velocity_change

SENSED_FIELDS = ("x", "y", "theta", "v", "omega", "alpha", "accel")


def lag_coefficient(dt: float, tau: float) -> float:
    """``a = 1 - exp(-dt / tau)`` of the exact discrete first-order lag; ``1`` (no lag) for ``tau = 0``."""
    return 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)


def first_order_lag(v: torch.Tensor, v_target: torch.Tensor, a: float) -> torch.Tensor:
    """One step ``v + a (v_target - v)`` of the actuator lag ``[..., 2]``; exactly ``v_target`` for ``a = 1``."""
    return v_target if a >= 1.0 else v + a * (v_target - v)


def sample_gains(k: int, n: int, spread: float, generator: torch.Generator) -> torch.Tensor:
    """Per-follower gain factors ``[k, n, 1]``, uniform in ``[1 - spread, 1 + spread]``."""
    return 1.0 + spread * (2.0 * torch.rand(k, n, 1, generator=generator) - 1.0)


def sample_drift(k: int, speed: float, generator: torch.Generator) -> torch.Tensor:
    """World-frame drift velocities ``[k, 2]`` of magnitude ``speed`` and uniform direction."""
    angle = 2.0 * math.pi * torch.rand(k, generator=generator)
    return speed * torch.stack((torch.cos(angle), torch.sin(angle)), -1)


def actuate(v_cmd: torch.Tensor, v_motor: torch.Tensor, gain: torch.Tensor, drift: torch.Tensor,
            noise: torch.Tensor | None, lag_a: float,
            max_change: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Actual follower velocities from commands.

    ``v_cmd``, ``v_motor [B, N, 2]`` (world frame), ``gain [B, N, 1]``, ``drift [B, 2]``, ``noise``
    ``[B, N, 2]`` or ``None``. ``max_change = a_f dt`` (``FollowerConfig.max_accel``; ``None``: off) limits the
    motor's own velocity change per step after the lag (the actuator cannot accelerate faster, whatever the lag
    asks); drift and noise act on the body, outside the actuator. Returns ``(v [B, N, 2], v_motor' [B, N, 2])``:
    the velocity the robot moves with over the step and the new motor state.
    """
    motor = first_order_lag(v_motor, gain * v_cmd, lag_a)
    if max_change is not None:
        motor = limit_velocity_change(v_motor, motor, max_change)
    v = motor + drift.unsqueeze(-2)
    return (v if noise is None else v + noise), motor


def push_history(history: torch.Tensor, newest: torch.Tensor) -> torch.Tensor:
    """Shift ``history [B, K+1, F]`` (index 0 newest) by one step and put ``newest [B, F]`` first."""
    return torch.cat((newest.unsqueeze(1), history[:, :-1]), 1)


def delayed(history: torch.Tensor) -> torch.Tensor:
    """The oldest entry ``[B, F]`` of ``history [B, K+1, F]``: the value ``K`` steps ago."""
    return history[:, -1]


def noisy_message(message: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
    """Sensed leader message ``[B, 4] = (x, y, theta, v)``: ``message + noise``, heading wrapped."""
    if noise is None:
        return message
    out = message + noise
    return torch.cat((out[:, :2], wrap_angle(out[:, 2:3]), out[:, 3:]), -1)


def sensed_leader_state(message: torch.Tensor, previous: torch.Tensor | None, dt: float) -> torch.Tensor:
    """Sensed leader state ``[B, 7] = (x, y, theta, v, omega, alpha, dv/dt)`` from the sensed message
    ``[B, 4]`` and the previous sensed state ``[B, 7]`` (``None`` at reset: rates zero)."""
    if previous is None:
        zeros = torch.zeros_like(message[:, :3])
        return torch.cat((message, zeros), -1)
    omega = leader_angular_velocity(message[:, 2], previous[:, 2], dt)
    alpha = leader_angular_acceleration(omega, previous[:, 4], dt)
    accel = (message[:, 3] - previous[:, 3]) / dt
    return torch.cat((message, torch.stack((omega, alpha, accel), -1)), -1)
