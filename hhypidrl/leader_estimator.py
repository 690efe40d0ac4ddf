"""Leader-state estimation over a delayed, noisy radio link, as pure batched tensor functions (SPEC §12;
issue 20; docs/link.md).

At state ``t`` a follower holds the leader message of ``k`` steps ago: the noisy pose ``z = P_{t-k}`` and the
commands the leader broadcast with its messages, ``I_{t-k}, I_{t-k-1}, ...`` (exact: a digital message on the
same link). The command ``I_s = (v_{s+1}, omega_{s+1})`` is the input of the leader's discrete motion model from
``s`` to ``s+1`` (``kinematics.ackermann_step`` moves the pose with the *new* speed and yaw rate):

    ``x' = x + v' cos(theta) dt``, ``y' = y + v' sin(theta) dt``, ``theta' = theta + omega' dt``.

So rolling the received pose forward ``k`` steps with the newest received command ``I_{t-k}`` gives ``P_t`` exactly
for ``k = 1`` (and for any ``k`` while the command stays constant); the remaining ``k - 1`` steps hold the last
command. ``predict`` rolls the received pose forward as it is; ``kalman`` first filters it with an extended
Kalman filter on the same model (the received commands as input, the noisy pose as measurement), then rolls
the filtered pose forward. Shapes: ``B`` worlds; a pose is ``(x, y, theta) [B, 3]``, a command
``(v, omega) [B, 2]``, a covariance ``[B, 3, 3]``.
"""
from __future__ import annotations

import torch

from .geometry import wrap_angle

ESTIMATORS = ("none", "predict", "kalman")


def pose_step(pose: torch.Tensor, command: torch.Tensor, dt: float) -> torch.Tensor:
    """One step of the leader's pose ``[B, 3]`` under ``command = (v', omega') [B, 2]``, heading wrapped."""
    x, y, th = pose.unbind(-1)
    v, omega = command.unbind(-1)
    return torch.stack((x + v * torch.cos(th) * dt, y + v * torch.sin(th) * dt, wrap_angle(th + omega * dt)), -1)


def roll_forward(pose: torch.Tensor, command: torch.Tensor, steps: int, dt: float) -> torch.Tensor:
    """``pose [B, 3]`` moved ``steps`` steps ahead holding ``command [B, 2]``; ``steps = 0`` returns it as is."""
    for _ in range(steps):
        pose = pose_step(pose, command, dt)
    return pose


def roll_plan(pose: torch.Tensor, plan: torch.Tensor, dt: float) -> torch.Tensor:
    """``pose [B, 3]`` moved one step per command of ``plan [B, k, 2]`` (the leader's broadcast plan)."""
    for j in range(plan.shape[1]):
        pose = pose_step(pose, plan[:, j], dt)
    return pose


def motion_jacobian(pose: torch.Tensor, command: torch.Tensor, dt: float) -> torch.Tensor:
    """``d pose_step / d pose [B, 3, 3]`` at ``pose``: the identity plus the heading's effect on the position."""
    th = pose[..., 2]
    v = command[..., 0]
    jac = torch.eye(3, dtype=pose.dtype, device=pose.device).expand(*pose.shape[:-1], 3, 3).clone()
    jac[..., 0, 2] = -v * torch.sin(th) * dt
    jac[..., 1, 2] = v * torch.cos(th) * dt
    return jac


def noise_covariance(pos_std: float, heading_std: float, like: torch.Tensor) -> torch.Tensor:
    """Diagonal covariance ``[3, 3]`` of independent position (per axis) and heading noise, in ``like``'s dtype."""
    var = torch.tensor([pos_std ** 2, pos_std ** 2, heading_std ** 2], dtype=like.dtype, device=like.device)
    return torch.diag(var)


def ekf_predict(mean: torch.Tensor, cov: torch.Tensor, command: torch.Tensor, dt: float,
                process: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """EKF time update with the received command: ``(f(mean, I), F cov F^T + Q)``; ``process = Q [3, 3]``."""
    jac = motion_jacobian(mean, command, dt)
    return pose_step(mean, command, dt), jac @ cov @ jac.transpose(-1, -2) + process


def ekf_update(mean: torch.Tensor, cov: torch.Tensor, z: torch.Tensor,
               measurement: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """EKF measurement update with a direct, noisy pose ``z [B, 3]`` (``H = I``, ``R = measurement [3, 3]``).
    The heading innovation is wrapped; the covariance uses the Joseph form, symmetric and positive whatever
    the rounding."""
    innovation = z - mean
    innovation = torch.cat((innovation[..., :2], wrap_angle(innovation[..., 2:])), -1)
    s = cov + measurement
    gain = torch.linalg.solve(s, cov).transpose(-1, -2)
    mean = mean + (gain @ innovation.unsqueeze(-1)).squeeze(-1)
    mean = torch.cat((mean[..., :2], wrap_angle(mean[..., 2:])), -1)
    eye = torch.eye(3, dtype=cov.dtype, device=cov.device)
    keep = eye - gain
    cov = keep @ cov @ keep.transpose(-1, -2) + gain @ measurement @ gain.transpose(-1, -2)
    return mean, cov


def kalman_init(z: torch.Tensor, measurement: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The filter at the first message: the measured pose ``z [B, 3]`` with the measurement's covariance."""
    return z.clone(), measurement.expand(*z.shape[:-1], 3, 3).clone()


def kalman_step(mean: torch.Tensor, cov: torch.Tensor, command: torch.Tensor, z: torch.Tensor, dt: float,
                process: torch.Tensor, measurement: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Predict with the command ``I_{s-1}`` that moved the leader to ``s``, then correct with ``z = P_s``."""
    return ekf_update(*ekf_predict(mean, cov, command, dt, process), z, measurement)


def estimated_state(pose: torch.Tensor, command: torch.Tensor, previous: torch.Tensor, dt: float) -> torch.Tensor:
    """The leader state ``[B, 7] = (x, y, theta, v, omega, alpha, dv/dt)`` the followers' law uses, from the
    estimated pose ``[B, 3]``, the newest received command ``(v, omega) [B, 2]`` (the leader's speed and yaw rate
    now, exact for a delay of at most one step) and the previous such state ``[B, 7]`` (backward differences)."""
    alpha = (command[:, 1] - previous[:, 4]) / dt
    accel = (command[:, 0] - previous[:, 3]) / dt
    return torch.cat((pose, command, torch.stack((alpha, accel), -1)), -1)
