"""A follower disturbance observer as pure batched tensor functions (issue 20 item 2).

The env's actuator (:func:`hhypidrl.disturbances.actuate`) turns the sent command ``v_cmd`` into
``motor' = motor + a (g v_cmd - motor)``, ``v = motor' + w + n``. A follower knows what it sent and measures what
it got (``(p' - p) / dt``), so it runs the unit-gain motor model ``m' = m + a (v_cmd - m)``
(:func:`lag_model_step`); by linearity ``motor = g m`` and ``v = g m' + w + n``, a linear regression in
``theta = (g, w_x, w_y)`` that recursive least squares with forgetting estimates (:func:`observer_update`).
:func:`compensate` inverts the estimate: the command that makes the next ``v`` equal a desired velocity.

Contract, per step: ``v_cmd = saturate(compensate(v_des, theta, m, a))``; send ``v_cmd``; ``m' = lag_model_step(m,
v_cmd, a)`` with the *sent* (saturated) command; ``theta, P = observer_update(theta, P, m', v_measured, lambda)``;
``m <- m'``. Feeding the sent command keeps the model equal to the real motor (over ``g``) however long the
command saturates, and the regression then stays true, so nothing winds up: there is no integrator of the
slot error, only an estimate of the plant that saturation does not bias.

Per-follower state: ``m [..., N, 2]`` (zeros at reset, where the env's motor starts), ``theta [..., N, 3]``,
``P [..., N, 3, 3]`` (:func:`observer_init`). All in the dtype and device of the inputs; world frame.
"""
from __future__ import annotations

import torch

from .disturbances import first_order_lag
from .kinematics import limit_velocity_change

P0 = 1.0
FORGETTING = 0.99
GAIN_BAND = (0.5, 2.0)


def lag_model_step(model: torch.Tensor, v_cmd: torch.Tensor, lag_a: float,
                   max_change: torch.Tensor | float | None = None) -> torch.Tensor:
    """The unit-gain motor model ``m' = m + a (v_cmd - m)`` ``[..., N, 2]`` from the sent command ``v_cmd``.

    With ``m`` started where the motor is (over ``g``) and the true ``g``, ``v = g m' + w`` exactly (noise off).
    ``max_change = a_f dt`` applies the actuator's per-step change limit; the real motor limits ``g m``'s change
    to ``a_f dt``, so the model is exact while the limit is inactive (``max_change / g_hat [..., N, 1]`` makes it
    exact at the estimate).
    """
    nxt = first_order_lag(model, v_cmd, lag_a)
    return nxt if max_change is None else limit_velocity_change(model, nxt, max_change)


def observer_init(*batch_shape: int, p0: float = P0, dtype: torch.dtype = torch.float32,
                  device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Prior ``theta = (1, 0, 0)`` ``[*batch_shape, 3]`` (nominal gain, no drift) and ``P = p0 I``
    ``[*batch_shape, 3, 3]``; ``batch_shape`` ends in ``N``, e.g. ``observer_init(B, N)``."""
    theta = torch.zeros(*batch_shape, 3, dtype=dtype, device=device)
    theta[..., 0] = 1.0
    eye = torch.eye(3, dtype=dtype, device=device)
    return theta, (p0 * eye).expand(*batch_shape, 3, 3).clone()


def regressor(model_next: torch.Tensor) -> torch.Tensor:
    """Regressor ``H [..., N, 2, 3]`` of ``v = H theta``: rows ``[m'_x, 1, 0]`` and ``[m'_y, 0, 1]``."""
    eye = torch.eye(2, dtype=model_next.dtype, device=model_next.device)
    return torch.cat((model_next.unsqueeze(-1), eye.expand(*model_next.shape, 2)), -1)


def predict(theta: torch.Tensor, model_next: torch.Tensor) -> torch.Tensor:
    """The velocity ``g m' + w`` ``[..., N, 2]`` the estimate ``theta [..., N, 3]`` expects for ``m'``."""
    return theta[..., :1] * model_next + theta[..., 1:]


def observer_update(theta: torch.Tensor, P: torch.Tensor, model_next: torch.Tensor, v_realised: torch.Tensor,
                    forgetting: float = FORGETTING, p_max: float = P0) -> tuple[torch.Tensor, torch.Tensor]:
    """One recursive-least-squares step with exponential forgetting ``lambda`` (in ``[0.5, 1]``) on the two
    equations ``v = g m' + w``; returns the new ``(theta [..., N, 3], P [..., N, 3, 3])``.

    ``K = P H^T (lambda I + H P H^T)^-1``, ``theta' = theta + K (v - H theta)``, ``Q = P - K H P``. Plain forgetting
    ``P' = Q / lambda`` grows ``P`` without bound where the data do not excite a direction (a follower at rest:
    ``m' = 0``, ``g`` unobservable; or a constant ``m'``). Here forgetting saturates at the prior instead:
    ``P' = Q + c (Q - Q^2 / p_max)``, ``c = 1 / lambda - 1``, which scales each eigenvalue ``q`` of ``Q`` by
    ``1 + c (1 - q / p_max)``: about ``1 / lambda`` in the excited directions (``q << p_max``, memory about
    ``1 / (1 - lambda)`` steps), ``1`` at ``q = p_max``; so ``0 <= P <= p_max I`` stays true (pass the ``p0`` of
    :func:`observer_init`). A constant ``m'`` (holding a slot against the drift) identifies only ``g m' + w`` at
    that ``m'``, which is all :func:`compensate` needs there. ``g`` is clamped to :data:`GAIN_BAND` only as a
    numerical guard.
    """
    if not 0.5 <= forgetting <= 1.0:
        raise ValueError(f"observer_update: forgetting must lie in [0.5, 1], got {forgetting}")
    H = regressor(model_next)
    PHt = P @ H.transpose(-1, -2)
    S = forgetting * torch.eye(2, dtype=P.dtype, device=P.device) + H @ PHt
    K = torch.linalg.solve(S, PHt.transpose(-1, -2)).transpose(-1, -2)
    innovation = v_realised - predict(theta, model_next)
    theta = theta + (K @ innovation.unsqueeze(-1)).squeeze(-1)
    theta = torch.cat((theta[..., :1].clamp(*GAIN_BAND), theta[..., 1:]), -1)
    Q = P - K @ PHt.transpose(-1, -2)
    P = Q + (1.0 / forgetting - 1.0) * (Q - Q @ Q / p_max)
    return theta, 0.5 * (P + P.transpose(-1, -2))


def compensate(v_des: torch.Tensor, theta: torch.Tensor, model: torch.Tensor, lag_a: float) -> torch.Tensor:
    """The command ``[..., N, 2]`` that makes the next realised velocity ``v_des [..., N, 2]`` (world frame) under
    the estimate ``theta [..., N, 3]``, from the model state ``m [..., N, 2]`` before the step.

    Target model ``m'* = (v_des - w_hat) / g_hat``; with a lag (``lag_a < 1``) the lead command
    ``m + (m'* - m) / lag_a`` that the lag takes to ``m'*`` in one step; without, ``m'*`` itself. Unsaturated: the
    caller saturates it and feeds the sent command to :func:`lag_model_step`.
    """
    target = (v_des - theta[..., 1:]) / theta[..., :1]
    return target if lag_a >= 1.0 else model + (target - model) / lag_a
