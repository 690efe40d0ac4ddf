import math

import pytest
import torch

from hhypidrl.config import ControlConfig, FollowerConfig
from hhypidrl.control import (command_velocity, error_rate, feedforward_terms, feedforward_velocity,
                              leader_angular_acceleration, leader_angular_velocity, pd_closed_loop_matrix,
                              pd_velocity, residual_velocity)
from hhypidrl.formations import desired_positions, formation_offsets
from hhypidrl.kinematics import ackermann_step, omni_step

DT = 0.1
TRI = formation_offsets()


def _leader(steer_fn, steps, v0=2.4, phi0=0.0):
    """Leader states [steps+1] driven at constant speed by a steering-target schedule."""
    x, y, th = torch.zeros(1), torch.zeros(1), torch.zeros(1)
    v, phi = torch.tensor([v0]), torch.tensor([phi0])
    out = [(x, y, th, v)]
    for t in range(steps):
        x, y, th, v, phi = ackermann_step(x, y, th, v, phi, torch.zeros(1), torch.tensor([steer_fn(t)]), dt=DT,
                                          wheelbase=0.5, max_speed=3.0, max_accel=2.0, max_steer=math.pi / 6,
                                          max_steer_rate=math.pi / 3)
        out.append((x, y, th, v))
    return out


def test_slot_kinematics_straight_line():
    states = _leader(lambda t: 0.0, 50)
    p0 = desired_positions(torch.stack(states[0][:2], -1), states[0][2], TRI)
    p1 = desired_positions(torch.stack(states[-1][:2], -1), states[-1][2], TRI)
    torch.testing.assert_close(p1 - p0, torch.tensor([[[12.0, 0.0]] * 3]), atol=1e-4, rtol=0)
    ff = feedforward_velocity(torch.tensor([2.4]), torch.zeros(1), torch.zeros(1), TRI, DT, ControlConfig())
    torch.testing.assert_close(ff, torch.tensor([[[2.4, 0.0]] * 3]))


def test_slot_kinematics_constant_curvature_arc():
    phi = math.pi / 6
    omega = 2.4 * math.tan(phi) / 0.5
    radius = 2.4 / omega
    centre = torch.tensor([0.0, radius])  # left turn from the origin heading +x
    t = torch.linspace(0.0, 3.0, 31)
    pos = torch.stack((radius * torch.sin(omega * t), radius - radius * torch.cos(omega * t)), -1)
    p = desired_positions(pos, omega * t, TRI)  # [31, 3, 2]
    # each slot moves on a circle about the turn centre: radius |r - (0, R)|, angle advancing by omega t
    rho = (TRI - centre).norm(dim=-1)
    torch.testing.assert_close((p - centre).norm(dim=-1), rho.expand(31, 3), atol=1e-5, rtol=0)
    ang0 = torch.atan2(TRI[:, 1] - radius, TRI[:, 0])
    expect = centre + rho[:, None] * torch.stack((torch.cos(ang0 + omega * t[:, None]),
                                                  torch.sin(ang0 + omega * t[:, None])), -1)
    torch.testing.assert_close(p, expect, atol=1e-5, rtol=0)
    states = _leader(lambda t: 1.0, 3, v0=2.4, phi0=phi)
    # lin + tan is the slot's rigid-body velocity, of magnitude omega * rho
    terms = feedforward_terms(torch.tensor([2.4]), torch.tensor([omega]), torch.zeros(1), TRI, DT, ControlConfig())
    speed = (terms["lin"] + terms["tan"])[0].norm(dim=-1)
    torch.testing.assert_close(speed, omega * (TRI - torch.tensor([0.0, radius])).norm(dim=-1))
    # the measured leader rate is omega
    w = leader_angular_velocity(states[-1][2], states[-2][2], DT)
    assert w.item() == pytest.approx(omega, rel=1e-4)


def test_ff_term_signs_hand_values():
    r = torch.tensor([[-3.0, 2.0]])
    cfg = ControlConfig(ff_centripetal_scale=1.0)
    t = feedforward_terms(torch.tensor([1.0]), torch.tensor([2.0]), torch.tensor([3.0]), r, DT, cfg)
    torch.testing.assert_close(t["tan"], torch.tensor([[[-4.0, -6.0]]]))
    torch.testing.assert_close(t["cen"], torch.tensor([[[1.2, -0.8]]]))       # -w^2 [X, Y] dt
    torch.testing.assert_close(t["euler"], torch.tensor([[[-0.6, -0.9]]]))    # a [-Y, X] dt
    p = feedforward_terms(torch.tensor([1.0]), torch.tensor([2.0]), torch.tensor([3.0]), r, DT,
                          cfg.replace(ff_signs="paper"))
    torch.testing.assert_close(p["cen"], torch.tensor([[[1.2, 0.8]]]))        # [-w^2 X dt, w^2 Y dt]
    torch.testing.assert_close(p["euler"], torch.tensor([[[0.6, 0.9]]]))      # [a Y dt, -a X dt]
    half = feedforward_terms(torch.tensor([1.0]), torch.tensor([2.0]), torch.tensor([3.0]), r, DT, ControlConfig())
    torch.testing.assert_close(half["cen"], 0.5 * t["cen"])


def _ff_only_tracking(cfg, steer_fn, steps=300):
    """Max world-frame error of FF-only followers that start on their slots (true leader history)."""
    states = _leader(steer_fn, steps + 2)
    p, worst = None, 0.0
    for t in range(2, steps + 2):
        x, y, th, v = states[t]
        omega = leader_angular_velocity(th, states[t - 1][2], DT)
        alpha = leader_angular_acceleration(omega, leader_angular_velocity(states[t - 1][2], states[t - 2][2], DT), DT)
        if p is None:
            p = desired_positions(torch.stack((x, y), -1), th, TRI)
        v_ff = feedforward_velocity(v, omega, alpha, TRI, DT, cfg)
        v_world, _ = command_velocity(v_ff, torch.zeros_like(v_ff), torch.zeros_like(v_ff), th,
                                      cfg, FollowerConfig(max_speed=1e3))
        p = omni_step(p, v_world, DT)
        nx, ny, nth, _ = states[t + 1]
        worst = max(worst, (p - desired_positions(torch.stack((nx, ny), -1), nth, TRI)).norm(dim=-1).max().item())
    return worst


def test_feedforward_alone_tracks_hard_turning():
    steer = lambda t: 0.6 * math.sin(2 * math.pi * t / 100)  # noqa: E731  sweeps +-0.31 rad, reversing twice a 10 s cycle
    ff = ControlConfig(use_pd=False, use_rl=False)
    derived = _ff_only_tracking(ff, steer)
    paper = _ff_only_tracking(ff.replace(ff_signs="paper", ff_centripetal_scale=1.0), steer)
    spec_magnitude = _ff_only_tracking(ff.replace(ff_centripetal_scale=1.0), steer)
    no_cen_euler = _ff_only_tracking(ff.replace(ff_centripetal_scale=0.0), steer)
    assert derived < 0.05
    assert paper > 5 * derived
    assert spec_magnitude > 5 * derived and no_cen_euler > 5 * derived


def test_pd_spectral_radius_from_the_closed_loop_matrix():
    raw = torch.linalg.eigvals(pd_closed_loop_matrix(5.0, 1.5, DT, "raw"))
    filt = torch.linalg.eigvals(pd_closed_loop_matrix(5.0, 1.5, DT, "filtered", 0.1))
    assert raw.abs().max().item() == pytest.approx(1.8229, abs=1e-3)  # SPEC: poles 0.82 and -1.82
    assert sorted(round(z.real.item(), 2) for z in raw if abs(z) > 1e-6) == [-1.82, 0.82]
    assert filt.abs().max().item() == pytest.approx(0.843, abs=2e-3)
    assert filt.abs().max() < 1 < raw.abs().max()


@pytest.mark.parametrize("mode, rho", [("raw", 1.8229), ("filtered", 0.8431)])
def test_pd_spectral_radius_in_simulation(mode, rho):
    """A velocity-commanded point under PD alone, stepped by the library functions."""
    cfg = ControlConfig(derivative=mode, use_ff=False, use_rl=False)
    target = torch.zeros(1, 1, 2)
    p = torch.tensor([[[1e-12, 0.0]]])  # linear loop: start tiny so the unstable mode never meets the speed limit
    e_prev, rate = target - p, torch.zeros(1, 1, 2)
    norms = []
    for _ in range(60):
        e = target - p
        rate = error_rate(e, e_prev, rate, DT, cfg)
        v, _ = command_velocity(torch.zeros_like(e), pd_velocity(e, rate, cfg.kp, cfg.kd), torch.zeros_like(e),
                                torch.zeros(1), cfg, FollowerConfig(max_speed=1e6))
        p, e_prev = omni_step(p, v, DT), e
        norms.append((target - p).norm().item())
    growth = (norms[-1] / norms[-21]) ** (1 / 20)
    assert growth == pytest.approx(rho, rel=1e-2)
    # the simulation is the matrix iteration
    m = pd_closed_loop_matrix(cfg.kp, cfg.kd, DT, mode, cfg.filter_tau)
    s = torch.tensor([1e-12, 1e-12, 0.0], dtype=torch.float64)
    for _ in range(10):
        s = m @ s
    assert s[0].item() == pytest.approx(norms[9] * (1 if s[0] > 0 else -1), rel=1e-3)


def test_composition_rotates_and_saturates_once():
    cfg = ControlConfig()
    fol = FollowerConfig()
    a = torch.tensor([[[4.0, 0.0]]])
    v, v_local = command_velocity(a, a, a, torch.tensor([math.pi / 2]), cfg, fol)
    torch.testing.assert_close(v_local, torch.tensor([[[12.0, 0.0]]]))
    torch.testing.assert_close(v, torch.tensor([[[0.0, 5.4]]]), atol=1e-5, rtol=0)
    only_pd, _ = command_velocity(a, 0.5 * a, a, torch.zeros(1), cfg.replace(use_ff=False, use_rl=False), fol)
    torch.testing.assert_close(only_pd, torch.tensor([[[2.0, 0.0]]]))


def test_residual_scaling_and_switches():
    torch.testing.assert_close(residual_velocity(torch.tensor([[[2.0, -0.5]]]), 0.7), torch.tensor([[[0.7, -0.35]]]))
    with pytest.raises(ValueError, match="at least one"):
        ControlConfig(use_ff=False, use_pd=False, use_rl=False)
    with pytest.raises(ValueError, match="derivative"):
        ControlConfig(derivative="smooth")
