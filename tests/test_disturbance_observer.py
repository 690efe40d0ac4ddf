"""The follower disturbance observer (issue 20 item 2): exact inversion of the env's actuator under the true
parameters, exact identification without noise, and closed loops with ``hhypidrl.disturbances.actuate`` as the
plant and a P controller toward a slot (``v_des = v_slot + K_p (slot - p)``, saturated to ``v_f,max``)."""
import math
from dataclasses import dataclass

import pytest
import torch

from hhypidrl import disturbance_observer as obs
from hhypidrl import disturbances as dist
from hhypidrl.config import FollowerConfig
from hhypidrl.kinematics import saturate_follower_velocity

DT = 0.1
KP = 5.0
CFG = FollowerConfig()
TAU = 0.15


@dataclass
class Loop:
    """Closed-loop state ``[B, N, ...]`` and the trajectory of a run (``[T, B, N, ...]``)."""

    p: torch.Tensor
    motor: torch.Tensor
    model: torch.Tensor
    theta: torch.Tensor
    P: torch.Tensor
    t: float = 0.0
    integral: torch.Tensor | None = None
    err: torch.Tensor | None = None
    thetas: torch.Tensor | None = None
    Ps: torch.Tensor | None = None
    ps: torch.Tensor | None = None
    saturated: torch.Tensor | None = None


def _start(p):
    theta, P = obs.observer_init(*p.shape[:-1])
    return Loop(p.clone(), torch.zeros_like(p), torch.zeros_like(p), theta, P, integral=torch.zeros_like(p))


def _run(loop, slot, seconds, gain, drift, observe, tau=0.0, noise=0.0, forgetting=obs.FORGETTING, ki=0.0, seed=0):
    """Advance ``loop`` by ``seconds``; ``slot(t) -> [B, N, 2]``, ``observe [B]``: compensate through the observer
    (else send ``v_des``), ``ki``: a naive integral of the slot error (no anti-windup)."""
    a = dist.lag_coefficient(DT, tau)
    gen = torch.Generator().manual_seed(seed)
    on = observe[:, None, None]
    rec = {"err": [], "thetas": [], "Ps": [], "ps": [], "saturated": []}
    for _ in range(round(seconds / DT)):
        s, s_next = slot(loop.t), slot(loop.t + DT)
        e = s - loop.p
        loop.integral = loop.integral + e * DT
        v_des = (s_next - s) / DT + KP * e + ki * loop.integral
        raw = torch.where(on, obs.compensate(v_des, loop.theta, loop.model, a), v_des)
        cmd = saturate_follower_velocity(raw, CFG)
        n = noise * torch.randn(loop.p.shape, generator=gen) if noise else None
        v, loop.motor = dist.actuate(cmd, loop.motor, gain, drift, n, a)
        p_next = loop.p + v * DT
        loop.model = obs.lag_model_step(loop.model, cmd, a)
        loop.theta, loop.P = obs.observer_update(loop.theta, loop.P, loop.model, (p_next - loop.p) / DT, forgetting)
        loop.p, loop.t = p_next, loop.t + DT
        for key, value in (("err", (s_next - loop.p).norm(dim=-1)), ("thetas", loop.theta), ("Ps", loop.P),
                           ("ps", loop.p), ("saturated", raw.norm(dim=-1) > CFG.max_speed)):
            rec[key].append(value)
    for key, values in rec.items():
        setattr(loop, key, torch.stack(values))
    return loop


def _circle(centres, radius=2.0, rate=1.0):
    """Slots ``[B, N, 2]`` on circles of ``radius`` about ``centres [B, N, 2]`` at ``rate`` [rad/s], phases spread."""
    phase = torch.arange(centres.shape[-2], dtype=torch.float32) * 2.0

    def slot(t):
        angle = rate * t + phase
        return centres + radius * torch.stack((torch.cos(angle), torch.sin(angle)), -1)
    return slot


def _truth(gain, drift):
    """``theta = (g, w_x, w_y)`` ``[B, N, 3]`` of the env's parameters ``gain [B, N, 1]``, ``drift [B, 2]``."""
    return torch.cat((gain, drift.unsqueeze(-2).expand(*gain.shape[:-1], 2)), -1)


BOTH = torch.tensor([True, False])


@pytest.mark.parametrize("tau", [0.0, TAU])
def test_compensate_then_actuate_gives_v_des_exactly(tau):
    """With the true theta and the model at the motor over g, the compensated command realises v_des in one step
    (float32, 1e-5), the model tracks the motor over g, and the prediction is the realised velocity."""
    gen = torch.Generator().manual_seed(0)
    a = dist.lag_coefficient(DT, tau)
    gain = dist.sample_gains(3, 4, 0.1, gen)
    drift = dist.sample_drift(3, 0.3, gen)
    model = torch.randn(3, 4, 2, generator=gen)
    v_des = torch.randn(3, 4, 2, generator=gen)
    theta = _truth(gain, drift)
    cmd = obs.compensate(v_des, theta, model, a)
    v, motor = dist.actuate(cmd, gain * model, gain, drift, None, a)
    model_next = obs.lag_model_step(model, cmd, a)
    assert cmd.dtype == torch.float32
    torch.testing.assert_close(v, v_des, atol=1e-5, rtol=0)
    torch.testing.assert_close(gain * model_next, motor, atol=1e-5, rtol=0)
    torch.testing.assert_close(obs.predict(theta, model_next), v, atol=1e-5, rtol=0)


def test_lag_model_step_with_a_change_limit_matches_the_actuator_at_unit_gain():
    """The model's change limit is the actuator's own: at g = 1 the model is the motor while the limit binds."""
    gen = torch.Generator().manual_seed(1)
    a = dist.lag_coefficient(DT, TAU)
    model, cmd = torch.randn(2, 3, 2, generator=gen), 5.0 * torch.randn(2, 3, 2, generator=gen)
    _, motor = dist.actuate(cmd, model, torch.ones(2, 3, 1), torch.zeros(2, 2), None, a, max_change=0.2)
    torch.testing.assert_close(obs.lag_model_step(model, cmd, a, max_change=0.2), motor, atol=1e-6, rtol=0)
    torch.testing.assert_close((motor - model).norm(dim=-1), torch.full((2, 3), 0.2), atol=1e-6, rtol=0)


def test_rls_without_forgetting_is_the_regularised_least_squares_solution():
    """At lambda = 1 the recursion is exactly batch least squares with the prior ``theta_0``, weight ``I / p0``:
    ``theta = (I / p0 + sum H^T H)^-1 (theta_0 / p0 + sum H^T v)``, solved here directly in float64."""
    gen = torch.Generator().manual_seed(2)
    m = 2.0 * torch.randn(15, 4, 2, generator=gen)
    v = 0.9 * m + torch.tensor([0.3, -0.2]) + 0.1 * torch.randn(15, 4, 2, generator=gen)
    theta, P = obs.observer_init(4)
    for k in range(15):
        theta, P = obs.observer_update(theta, P, m[k], v[k], 1.0)
    H = obs.regressor(m.double())
    Ht = H.transpose(-1, -2)
    info = torch.eye(3, dtype=torch.float64) / obs.P0 + (Ht @ H).sum(0)
    rhs = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64) / obs.P0 + (Ht @ v.double().unsqueeze(-1)).sum(0)[..., 0]
    torch.testing.assert_close(theta.double(), torch.linalg.solve(info, rhs), atol=1e-5, rtol=0)
    torch.testing.assert_close(P.double(), torch.linalg.inv(info), atol=1e-6, rtol=1e-4)


def test_rls_identifies_theta_from_exciting_noise_free_data():
    """Any leading shape; with rich regressors and no noise RLS at lambda = 0.98 forgets the prior and recovers
    (g, w) to float32 precision in 400 steps (the prior's weight is down to lambda^400 = 3e-4), and the work stays
    in the inputs' dtype."""
    gen = torch.Generator().manual_seed(2)
    gain = 0.8 + 0.4 * torch.rand(2, 5, 3, 1, generator=gen)
    truth = torch.cat((gain, torch.randn(2, 5, 3, 2, generator=gen)), -1)
    theta, P = obs.observer_init(2, 5, 3)
    assert theta.shape == (2, 5, 3, 3) and P.shape == (2, 5, 3, 3, 3)
    torch.testing.assert_close(theta[0, 0, 0], torch.tensor([1.0, 0.0, 0.0]))
    torch.testing.assert_close(P[1, 4, 2], obs.P0 * torch.eye(3))
    for _ in range(400):
        m = 3.0 * torch.randn(2, 5, 3, 2, generator=gen)
        theta, P = obs.observer_update(theta, P, m, obs.predict(truth, m), 0.98)
    torch.testing.assert_close(theta, truth, atol=1e-4, rtol=0)
    theta64, P64 = obs.observer_init(1, 2, dtype=torch.float64)
    out = obs.observer_update(theta64, P64, torch.ones(1, 2, 2, dtype=torch.float64),
                              torch.ones(1, 2, 2, dtype=torch.float64))
    assert all(x.dtype == torch.float64 for x in out)
    with pytest.raises(ValueError, match="forgetting"):
        obs.observer_update(theta, P, m, m, 0.3)


def test_pure_drift_is_cancelled_and_the_plain_loop_keeps_w_over_kp():
    """Drift 0.3 m/s, no gain error, no lag, fixed slots 1 m away: after 20 s the observer's loop sits on the slot
    (< 0.01 m) while the plain P loop keeps the steady error |w| / K_p = 0.06 m."""
    drift = 0.3 * torch.tensor([[0.6, 0.8], [0.6, 0.8]])
    slots = torch.tensor([[[0.0, 0.0], [3.0, 1.0], [-2.0, 2.0]]]).expand(2, 3, 2)
    loop = _run(_start(slots + torch.tensor([1.0, 0.0])), lambda t: slots, 20.0, torch.ones(2, 3, 1), drift, BOTH)
    final = loop.err[-1]
    assert final[0].max() < 0.01
    torch.testing.assert_close(final[1], torch.full((3,), 0.3 / KP), atol=1e-3, rtol=0)
    torch.testing.assert_close(loop.theta[0, :, 1:], drift[0].expand(3, 2), atol=0.01, rtol=0)


def test_gain_errors_in_a_steady_turn_are_compensated():
    """Gains 0.9 and 1.1, slots on a 2 m circle at 1 rad/s (2 m/s): the observer's loop holds < 0.01 m over the
    last 5 s of 20; the plain loop lags by about |1 - g| 2 m/s / K_p = 0.04 m."""
    gain = torch.tensor([[[0.9], [1.1]]]).expand(2, 2, 1)
    slot = _circle(torch.zeros(2, 2, 2))
    loop = _run(_start(slot(0.0) + 0.5), slot, 20.0, gain, torch.zeros(2, 2), BOTH)
    late = loop.err[-50:].amax(0)
    assert late[0].max() < 0.01
    assert late[1].min() > 0.03
    torch.testing.assert_close(loop.theta[0, :, 0], gain[0, :, 0], atol=1e-3, rtol=0)


def test_lead_compensation_with_a_known_lag_drift_and_gain():
    """Lag tau = 0.15 s, drift 0.28 m/s, gains 0.9 / 1.1 in the turn: lead plus observer < 0.01 m over the last
    5 s of 25; the plain loop is off by more than 5 cm."""
    gain = torch.tensor([[[0.9], [1.1]]]).expand(2, 2, 1)
    drift = torch.tensor([[0.2, -0.2], [0.2, -0.2]])
    slot = _circle(torch.zeros(2, 2, 2))
    loop = _run(_start(slot(0.0) + 0.5), slot, 25.0, gain, drift, BOTH, tau=TAU)
    late = loop.err[-50:].amax(0)
    assert late[0].max() < 0.01
    assert late[1].min() > 0.05
    torch.testing.assert_close(loop.theta[0], _truth(gain, drift)[0], atol=1e-3, rtol=0)


def test_no_windup_through_a_long_saturation():
    """A converged observer, then the slot jumps 14 m away against the drift: the command saturates for over 2 s,
    the estimate stays within 0.005 of the truth throughout, and the follower closes with no overshoot beyond 1 cm.
    A naive integral of the slot error (K_i = 1) through the same saturation overshoots by more than 1 m."""
    gain = torch.tensor([[[0.9], [1.1]]])
    drift = torch.tensor([[0.3, 0.0]])
    truth = _truth(gain, drift)
    circle = _circle(torch.zeros(1, 2, 2))
    loop = _run(_start(circle(0.0)), circle, 20.0, gain, drift, torch.tensor([True]))
    away = torch.tensor([-14.0, 0.0])
    target = loop.p + away
    loop = _run(loop, lambda t: target, 8.0, gain, drift, torch.tensor([True]))
    assert loop.saturated[:, 0].sum(0).min() > 2.0 / DT
    assert (loop.thetas - truth).abs().max() < 0.005
    direction = away / away.norm()
    past = ((loop.ps - target) * direction).sum(-1)
    assert past.max() < 0.01
    assert loop.err[-1].max() < 0.01

    naive = _run(_start(target[:, :1] - away), lambda t: target[:, :1], 8.0, gain[:, :1], drift,
                 torch.tensor([False]), ki=1.0)
    assert naive.saturated.sum() > 2.0 / DT
    assert ((naive.ps - target[:, :1]) * direction).sum(-1).max() > 1.0


def test_at_rest_the_covariance_stays_bounded():
    """Parked followers for 60 s at forgetting 0.98: with no drift m' = 0, g is unobservable; plain forgetting would
    grow P_gg by 0.98^-600 (about 2e5). Here P stays within [0, p0 I], P_gg rests at p0, the drift block at most at
    plain RLS's fixed point 1 - lambda, theta stays (1, 0, 0); against a 0.3 m/s drift (m' constant) P is bounded
    alike and the follower holds its slot."""
    slots = torch.tensor([[[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]]).expand(2, 3, 2)
    drift = torch.tensor([[0.0, 0.0], [0.0, 0.3]])
    loop = _run(_start(slots), lambda t: slots, 60.0, torch.ones(2, 3, 1), drift, torch.tensor([True, True]),
                forgetting=0.98)
    eig = torch.linalg.eigvalsh(loop.Ps)
    assert eig.min() > -1e-6 and eig.max() < obs.P0 * (1 + 1e-5)
    torch.testing.assert_close(loop.P[0, :, 0, 0], torch.full((3,), obs.P0))
    w_block = torch.diagonal(loop.P[0, :, 1:, 1:], dim1=-2, dim2=-1)
    assert ((w_block <= 0.02) & (w_block > 0.019)).all()
    torch.testing.assert_close(loop.theta[0], torch.tensor([1.0, 0.0, 0.0]).expand(3, 3))
    assert torch.isfinite(loop.thetas).all()
    assert loop.err[-1, 1].max() < 0.01


def test_the_estimate_under_velocity_noise_matches_the_forgetting_window():
    """Noise 0.05 m/s per axis, forgetting 0.98 (memory 1 / (1 - lambda) = 50 steps), 24 followers turning with
    random gains and drifts. Exponentially weighted LS has covariance sigma^2 (1 - lambda) / (1 + lambda) R^-1 with
    R the per-step information (1 for each drift axis): sigma_w = 0.05 * sqrt(0.02 / 1.98) = 0.005 m/s; g sees
    |m'|^2 of about 4, so sigma_g is about half that. Over the last 10 s of 30 the drift errors' RMS lies within
    [0.7, 1.4] sigma_w and none beyond 5 sigma_w; g's RMS is below sigma_w."""
    gen = torch.Generator().manual_seed(3)
    gain, drift = dist.sample_gains(8, 3, 0.1, gen), dist.sample_drift(8, 0.3, gen)
    slot = _circle(5.0 * torch.randn(8, 3, 2, generator=gen))
    loop = _run(_start(slot(0.0)), slot, 30.0, gain, drift, torch.ones(8, dtype=torch.bool), noise=0.05,
                forgetting=0.98, seed=4)
    error = loop.thetas[-100:] - _truth(gain, drift)
    sigma_w = 0.05 * math.sqrt(0.02 / 1.98)
    rms_w = error[..., 1:].pow(2).mean().sqrt()
    assert 0.7 * sigma_w < rms_w < 1.4 * sigma_w
    assert error[..., 1:].abs().max() < 5 * sigma_w
    assert error[..., 0].pow(2).mean().sqrt() < sigma_w
