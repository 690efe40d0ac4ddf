"""The leader's acceleration feasibility (SPEC §13, issue 19): the one-step condition against slot positions
integrated independently, the limit's property over random formations, its observation features."""
import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from hhypidrl.accel_feasibility import (accel_limit_features, command_targets, limit_leader_accel,
                                        max_slot_velocity_change, slot_velocity_change)
from hhypidrl.config import ConfigError, FeasibilityConfig, FormationConfig, LeaderConfig, LeaderEnvConfig
from hhypidrl.envs import make_leader_env
from hhypidrl.feasibility import limit_leader_action, slot_speeds
from hhypidrl.kinematics import ackermann_step

DT = 0.1
ROBOT = LeaderConfig()


def _step(pose, v, phi, action):
    return ackermann_step(pose[:, 0], pose[:, 1], pose[:, 2], v, phi, action[:, 0], action[:, 1], dt=DT,
                          wheelbase=ROBOT.wheelbase, max_speed=ROBOT.max_speed, max_accel=ROBOT.max_accel,
                          max_steer=ROBOT.max_steer, max_steer_rate=ROBOT.max_steer_rate)


def _slots(pose, offsets):
    """World positions ``[B, N, 2]`` of the slots of the leader at ``pose [B, 3]`` (float64)."""
    c, s = torch.cos(pose[:, 2:3]), torch.sin(pose[:, 2:3])
    x, y = offsets[:, 0], offsets[:, 1]
    return torch.stack((pose[:, :1] + c * x - s * y, pose[:, 1:2] + s * x + c * y), -1)


def _random_formations(g, b, n):
    """``[b, n, 2]`` offsets behind and beside the leader, 1.5-7 m away (float64)."""
    r = 1.5 + 5.5 * torch.rand(b, n, generator=g, dtype=torch.float64)
    a = math.pi * (0.5 + torch.rand(b, n, generator=g, dtype=torch.float64))
    return torch.stack((r * torch.cos(a), r * torch.sin(a)), -1)


def _drive(offsets, steps, a_f, limited, seed=0, b=8):
    """Random aggressive leader actions from rest in ``b`` worlds per formation of ``offsets [F, N, 2]``, limited or
    not; returns slot velocities ``[T, F b, N, 2]`` from differenced slot positions and slot speeds ``[T, F b, N]``."""
    g = torch.Generator().manual_seed(seed)
    vel, speed = [], []
    s_max = 0.9 * 5.4
    for r in offsets:
        pose = torch.zeros(b, 3, dtype=torch.float64)
        v = phi = torch.zeros(b, dtype=torch.float64)
        vel_f, speed_f = [], []
        for _ in range(steps):
            action = (2 * torch.rand(b, 2, generator=g, dtype=torch.float64) - 1).sign()
            if limited:
                action = limit_leader_action(action, v, phi, r, max_slot_speed=s_max, robot=ROBOT, dt=DT)
                action = limit_leader_accel(action, v, phi, r, max_change=0.9 * a_f * DT, robot=ROBOT, dt=DT,
                                            max_slot_speed=s_max)
            before = _slots(pose, r)
            x, y, th, v, phi = _step(pose, v, phi, action)
            pose = torch.stack((x, y, th), -1)
            vel_f.append((_slots(pose, r) - before) / DT)
            speed_f.append(slot_speeds(v, v * torch.tan(phi) / ROBOT.wheelbase, r))
        vel.append(torch.stack(vel_f))
        speed.append(torch.stack(speed_f))
    return torch.cat(vel, 1), torch.cat(speed, 1)


def test_slot_velocity_change_equals_differenced_slot_positions():
    g = torch.Generator().manual_seed(1)
    offsets = _random_formations(g, 1, 4)[0]
    b = 32
    pose = torch.cat((10 * torch.rand(b, 2, generator=g, dtype=torch.float64),
                      math.pi * (2 * torch.rand(b, 1, generator=g, dtype=torch.float64) - 1)), -1)
    v = 3 * torch.rand(b, generator=g, dtype=torch.float64)
    phi = ROBOT.max_steer * (2 * torch.rand(b, generator=g, dtype=torch.float64) - 1)
    # the previous step that led to (v, phi): it used the same v, phi (Euler with the new values)
    prev_pose = torch.stack((pose[:, 0], pose[:, 1], pose[:, 2] - v * torch.tan(phi) / ROBOT.wheelbase * DT), -1)
    prev_pose[:, 0] -= v * torch.cos(prev_pose[:, 2]) * DT
    prev_pose[:, 1] -= v * torch.sin(prev_pose[:, 2]) * DT
    action = 2 * torch.rand(b, 2, generator=g, dtype=torch.float64) - 1
    x, y, th, v1, phi1 = _step(pose, v, phi, action)
    nxt = torch.stack((x, y, th), -1)
    u_prev = (_slots(pose, offsets) - _slots(prev_pose, offsets)) / DT
    u_next = (_slots(nxt, offsets) - _slots(pose, offsets)) / DT
    c, s = torch.cos(pose[:, 2:3]), torch.sin(pose[:, 2:3])
    d = u_next - u_prev                                              # world frame -> leader frame at t
    local = torch.stack((c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]), -1)
    got = slot_velocity_change(v, phi, v1, phi1, offsets, wheelbase=ROBOT.wheelbase, dt=DT)
    assert torch.allclose(got, local, atol=1e-9)
    v1c, phi1c = command_targets(action, v, phi, ROBOT, DT)
    assert torch.allclose(v1c, v1) and torch.allclose(phi1c, phi1)


@pytest.mark.parametrize("a_f", [3.0, 2.0])
def test_limit_keeps_every_slot_within_the_acceleration_over_random_formations(a_f):
    g = torch.Generator().manual_seed(2)
    offsets = _random_formations(g, 24, 3)
    vel, speed = _drive(offsets, 60, a_f, limited=True)
    change = torch.cat((vel[:1], vel[1:] - vel[:-1])).norm(dim=-1)   # from rest: u_{-1} = 0
    assert float(change.max()) <= 0.9 * a_f * DT * (1 + 1e-6)         # 0 % of steps above the limit
    assert float(speed.max()) <= 0.9 * 5.4 * (1 + 1e-6)
    assert float(vel[-10:].norm(dim=-1).amax(-1).mean()) > 0.5        # and the leader still drives
    free, _ = _drive(offsets, 60, a_f, limited=False)
    free_change = torch.cat((free[:1], free[1:] - free[:-1])).norm(dim=-1).amax(-1)
    assert float((free_change > 0.9 * a_f * DT).double().mean()) > 0.3  # without it a large share is above


def test_feasible_commands_pass_unchanged_and_holding_stays_feasible():
    offsets = torch.tensor([[-2.0, 0.0], [-3.0, math.sqrt(3)], [-3.0, -math.sqrt(3)]], dtype=torch.float64)
    v = torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    phi = torch.tensor([0.0, 0.01, 0.0], dtype=torch.float64)
    gentle = torch.tensor([[0.1, 0.0], [0.0, 0.01 / ROBOT.max_steer], [0.5, 0.0]], dtype=torch.float64)
    out = limit_leader_accel(gentle, v, phi, offsets, max_change=0.27, robot=ROBOT, dt=DT)
    assert torch.equal(out, gentle)
    hard = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [1.0, 1.0]], dtype=torch.float64)
    out = limit_leader_accel(hard, v, phi, offsets, max_change=0.27, robot=ROBOT, dt=DT)
    v1, phi1 = command_targets(out, v, phi, ROBOT, DT)
    assert float(max_slot_velocity_change(v, phi, v1, phi1, offsets, wheelbase=ROBOT.wheelbase, dt=DT).max()) <= 0.27
    hold = max_slot_velocity_change(v1, phi1, v1, phi1, offsets, wheelbase=ROBOT.wheelbase, dt=DT)
    assert float(hold.max()) <= 0.5 * 0.27                            # the next state is holdable with room
    assert not torch.equal(out, hard)


def test_features_give_the_room_left():
    offsets = torch.tensor([[-2.0, 0.0], [-4.0, 0.0], [-6.0, 0.0]])
    v, phi = torch.tensor([0.0, 2.5]), torch.tensor([0.0, 0.0])
    f = accel_limit_features(v, phi, offsets, max_change=0.27, robot=ROBOT, dt=DT)
    assert f.shape == (2, 4)
    assert float(f[0, 2]) == 0.0 and float(f[0, 3]) == pytest.approx(1.0)   # at rest: speed up fully, no braking
    assert 0 < float(f[1, 1]) < 0.2 and float(f[1, 0]) == pytest.approx(-float(f[1, 1]), abs=1e-3)  # symmetric


def test_config_and_leader_env_observe_the_acceleration_room():
    with pytest.raises(ConfigError, match="follower_max_accel"):
        FeasibilityConfig(follower_max_accel=3.0)                     # needs enabled
    with pytest.raises(ConfigError, match="FeasibilityConfig.kappa_accel"):
        FeasibilityConfig(enabled=True, follower_max_accel=3.0, kappa_accel=0.0)
    feas = FeasibilityConfig(enabled=True, formation=FormationConfig(name="line"), follower_max_accel=3.0,
                             observe=True)
    assert feas.n_features == 7 and feas.max_slot_accel == pytest.approx(2.7)
    env = make_leader_env(LeaderEnvConfig(feasibility=feas), num_envs=4, seed=0)
    check_env_specs(env)
    assert env.reset()["observation"].shape == (4, 15)


TRIANGLE = torch.tensor([[-2.0, 0.0], [-3.0, math.sqrt(3)], [-3.0, -math.sqrt(3)]], dtype=torch.float64)


def _trap(axis_fallback):
    """Drive at full right lock, asking for full acceleration until the limit stops the speed (the hold bound), then
    ask to speed up and unlock together; returns the speed reached and the state after 20 such steps."""
    v, phi = torch.tensor([0.2], dtype=torch.float64), torch.tensor([-ROBOT.max_steer], dtype=torch.float64)
    kw = dict(max_change=0.27, robot=ROBOT, dt=DT, max_slot_speed=0.9 * 5.4, axis_fallback=axis_fallback)
    for _ in range(60):
        out = limit_leader_accel(torch.tensor([[1.0, -1.0]], dtype=torch.float64), v, phi, TRIANGLE, **kw)
        v, phi = command_targets(out, v, phi, ROBOT, DT)
    bound = float(v)
    for _ in range(20):
        out = limit_leader_accel(torch.tensor([[1.0, 1.0]], dtype=torch.float64), v, phi, TRIANGLE, **kw)
        v1, phi1 = command_targets(out, v, phi, ROBOT, DT)
        assert float(max_slot_velocity_change(v, phi, v1, phi1, TRIANGLE, wheelbase=ROBOT.wheelbase, dt=DT)) <= 0.27
        assert float(max_slot_velocity_change(v1, phi1, v1, phi1, TRIANGLE, wheelbase=ROBOT.wheelbase,
                                              dt=DT)) <= 0.5 * 0.27 * (1 + 1e-9)
        v, phi = v1, phi1
    return bound, float(v), float(phi)


def test_axis_fallback_frees_the_full_lock_trap():
    """At full lock on the hold bound, 'speed up and unlock' has no feasible point on the straight line (unlocking
    at a higher speed turns faster), so the plain limit holds the leader in its circle for good; the fallback
    unlocks it along the steering alone, within the limit at every step."""
    bound, v, phi = _trap(axis_fallback=False)
    assert 0.3 < bound < 1.5
    assert v == pytest.approx(bound, abs=1e-9) and phi == pytest.approx(-ROBOT.max_steer, abs=1e-9)
    bound_fb, v_fb, phi_fb = _trap(axis_fallback=True)
    assert bound_fb == pytest.approx(bound, abs=1e-9)
    assert phi_fb > -0.5 * ROBOT.max_steer


def test_axis_fallback_changes_nothing_where_the_line_moves():
    g = torch.Generator().manual_seed(4)
    v = 3.0 * torch.rand(256, generator=g, dtype=torch.float64)
    phi = ROBOT.max_steer * (2 * torch.rand(256, generator=g, dtype=torch.float64) - 1)
    action = 2 * torch.rand(256, 2, generator=g, dtype=torch.float64) - 1
    kw = dict(max_change=0.27, robot=ROBOT, dt=DT)
    plain = limit_leader_accel(action, v, phi, TRIANGLE, **kw)
    fb = limit_leader_accel(action, v, phi, TRIANGLE, axis_fallback=True, **kw)
    moved = (command_targets(plain, v, phi, ROBOT, DT)[1] != phi) | (command_targets(plain, v, phi, ROBOT, DT)[0] != v)
    assert moved.double().mean() > 0.5
    assert torch.equal(plain[moved], fb[moved])
