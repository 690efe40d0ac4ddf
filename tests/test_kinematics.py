import math

import pytest
import torch

from hhypidrl.config import LeaderConfig, WorldConfig
from hhypidrl.geometry import rotate, world_to_local, wrap_angle
from hhypidrl.kinematics import ackermann_step, turning_radius

R, W = LeaderConfig(), WorldConfig()
KW = dict(dt=W.dt, wheelbase=R.wheelbase, max_speed=R.max_speed, max_accel=R.max_accel, max_steer=R.max_steer,
          max_steer_rate=R.max_steer_rate)


def step(state, a, d, **over):
    x, y, th, v, phi = (torch.tensor([s], dtype=torch.float64) for s in state)
    out = ackermann_step(x, y, th, v, phi, torch.tensor([a], dtype=torch.float64),
                         torch.tensor([d], dtype=torch.float64), **{**KW, **over})
    return tuple(float(o) for o in out)


def test_wrap_and_rotate():
    a = torch.tensor([math.pi, -math.pi, 3 * math.pi / 2, 0.1])
    assert torch.allclose(wrap_angle(a), torch.tensor([-math.pi, -math.pi, -math.pi / 2, 0.1]))
    v = torch.tensor([[1.0, 0.0]])
    assert torch.allclose(rotate(v, torch.tensor([math.pi / 2])), torch.tensor([[0.0, 1.0]]), atol=1e-7)
    assert torch.allclose(world_to_local(torch.tensor([[0.0, 1.0]]), torch.tensor([math.pi / 2])),
                          torch.tensor([[1.0, 0.0]]), atol=1e-7)


def test_straight_line_constant_speed():
    s = (1.0, 2.0, math.pi / 4, 2.0, 0.0)
    for _ in range(10):
        s = step(s, 0.0, 0.0)
    assert s[0] == pytest.approx(1.0 + 2.0 * 1.0 * math.cos(math.pi / 4))
    assert s[1] == pytest.approx(2.0 + 2.0 * 1.0 * math.sin(math.pi / 4))
    assert s[2] == pytest.approx(math.pi / 4) and s[3] == pytest.approx(2.0)


def test_speed_update_comes_first_and_is_clamped():
    x, _, _, v, _ = step((0, 0, 0, 1.0, 0), 1.0, 0.0)
    assert v == pytest.approx(1.2) and x == pytest.approx(0.12)   # pose uses the new speed
    assert step((0, 0, 0, 2.95, 0), 1.0, 0.0)[3] == pytest.approx(3.0)
    assert step((0, 0, 0, 0.1, 0), -1.0, 0.0)[3] == 0.0            # no reverse
    assert step((0, 0, 0, 1.0, 0), 7.0, 0.0)[3] == pytest.approx(1.2)   # action clipped to [-1, 1]


def test_steering_rate_limit():
    phi = 0.0
    for k in range(1, 6):
        phi = step((0, 0, 0, 1.0, phi), 0.0, 1.0)[4]
        assert phi == pytest.approx(min(k * math.pi / 30, math.pi / 6))
    assert phi == pytest.approx(math.pi / 6)
    assert step((0, 0, 0, 1.0, math.pi / 6), 0.0, -1.0)[4] == pytest.approx(math.pi / 6 - math.pi / 30)
    assert step((0, 0, 0, 1.0, 0.0), 0.0, 0.1)[4] == pytest.approx(0.1 * math.pi / 6)   # small moves are exact


def test_constant_steering_drives_the_closed_form_circle():
    phi, v = math.pi / 6, 1.5
    dtheta = v * math.tan(phi) / R.wheelbase * W.dt
    s = (5.0, 5.0, 0.0, v, phi)
    pts = [s[:2]]
    for _ in range(40):
        s = step(s, 0.0, 1.0)
        pts.append(s[:2])
    pts = torch.tensor(pts, dtype=torch.float64)
    # Euler steps of length v dt turning by dtheta: vertices of a regular polygon, circumradius exact
    r_poly = v * W.dt / (2 * math.sin(dtheta / 2))
    d1, d2 = pts[1] - pts[0], pts[2] - pts[1]
    n1 = torch.tensor([-d1[1], d1[0]]) / d1.norm()
    centre = (pts[0] + pts[1]) / 2 + n1 * math.sqrt(r_poly ** 2 - (d1.norm() / 2) ** 2)
    assert torch.allclose((pts - centre).norm(dim=-1), torch.full((41,), r_poly, dtype=torch.float64), atol=1e-9)
    # ... and tends to L_d / tan(phi): relative gap 1 / (2 sin(x/2) / x) - 1 ~ dtheta^2 / 24
    assert r_poly == pytest.approx(float(turning_radius(torch.tensor(phi), R.wheelbase)), rel=1.05 * dtheta ** 2 / 24)
    assert float(turning_radius(torch.tensor(phi), R.wheelbase)) == pytest.approx(0.5 / math.tan(math.pi / 6))
    assert (d1[0] * d2[1] - d1[1] * d2[0]) > 0   # positive steering turns left


def test_heading_is_wrapped():
    th = step((0, 0, math.pi - 0.01, 3.0, math.pi / 6), 0.0, 1.0)[2]
    turn = 3.0 * math.tan(math.pi / 6) / 0.5 * 0.1
    assert th == pytest.approx(-math.pi - 0.01 + turn)
