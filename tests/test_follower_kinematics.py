import math

import torch

from hhypidrl.config import FollowerConfig
from hhypidrl.kinematics import (omni_step, omni_wheel_matrix, saturate_follower_velocity, saturate_speed,
                                 saturate_wheels)


def test_omni_step_is_eq2():
    p = omni_step(torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, -4.0]]), 0.1)
    torch.testing.assert_close(p, torch.tensor([[1.3, 1.6]]))


def test_speed_saturation_keeps_direction():
    v = torch.tensor([[30.0, 40.0], [1.0, 1.0], [0.0, 0.0]])
    out = saturate_speed(v, 5.4)
    torch.testing.assert_close(out[0], torch.tensor([3.24, 4.32]))
    torch.testing.assert_close(out[1:], v[1:])


def test_wheel_matrix_hand_values():
    m = omni_wheel_matrix(0.192, 0.06)
    # wheel at angle 0 drives along +y: vy = 0.06 m/s gives 1 rad/s
    torch.testing.assert_close(m[0], torch.tensor([0.0, 1 / 0.06, 3.2]), atol=1e-4, rtol=0)
    w = torch.tensor([1.0, 0.0, 0.0]) @ m.T
    torch.testing.assert_close(w, torch.tensor([0.0, -math.sin(2 * math.pi / 3), -math.sin(4 * math.pi / 3)]) / 0.06)


def test_wheel_saturation_never_exceeds_the_limit():
    g = torch.Generator().manual_seed(1)
    v = torch.randn(10_000, 2, generator=g) * 10
    cfg = FollowerConfig(saturation="wheels")
    out = saturate_follower_velocity(v, cfg)
    m = omni_wheel_matrix(cfg.wheel_to_centre, cfg.wheel_radius)
    wheels = torch.cat((out, torch.zeros(10_000, 1)), -1) @ m.T
    assert wheels.abs().max() <= cfg.max_wheel_speed * (1 + 1e-5)
    # direction kept, and the limit is reached where scaling happened
    cos = (out * v).sum(-1) / (out.norm(dim=-1) * v.norm(dim=-1))
    assert (cos > 1 - 1e-5).all()
    scaled = out.norm(dim=-1) < v.norm(dim=-1) - 1e-4
    torch.testing.assert_close(wheels[scaled].abs().amax(-1), torch.full((int(scaled.sum()),), cfg.max_wheel_speed))
    # between the speed limit (worst direction) and 2/sqrt(3) times it (best)
    speed = out[scaled].norm(dim=-1)
    assert speed.min() >= 5.4 - 1e-3 and speed.max() <= 5.4 * 2 / math.sqrt(3) + 1e-3


def test_saturate_wheels_direct():
    m = omni_wheel_matrix(0.192, 0.06)
    out = saturate_wheels(torch.tensor([[0.0, 10.0]]), 90.0, m)
    torch.testing.assert_close(out, torch.tensor([[0.0, 5.4]]))
