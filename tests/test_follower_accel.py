"""Followers with a finite acceleration (SPEC §13, issue 19): the actuator limits the velocity change per step to
``a_f dt``, alone and combined with the disturbance suite; off by default."""
import math

import pytest
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import check_env_specs

from hhypidrl import disturbances as dist
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import (ConfigError, ControlConfig, DisturbanceConfig, FollowerConfig, FormationEnvConfig)
from hhypidrl.envs import FormationEnv
from hhypidrl.kinematics import limit_velocity_change

DT = 0.1


class ParkedLeader(TensorDictModuleBase):
    """Brakes at rest with the wheels straight: the leader never moves, its frame is fixed."""

    def __init__(self):
        super().__init__()
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, td):
        obs = td.get("observation")
        return td.set("action", torch.stack((-torch.ones_like(obs[..., 0]), torch.zeros_like(obs[..., 0])), -1))


def _residual_only(a_scaling=5.0):
    return ControlConfig(use_ff=False, use_pd=False, use_rl=True, a_scaling=a_scaling)


def _constant_action_rollout(env, action, steps):
    def policy(td):
        return td.set(("followers", "action"), action.expand(*env.batch_size, env.n_followers, 2).clone())

    with torch.no_grad():
        return env.rollout(steps, policy, break_when_any_done=False)


def test_off_by_default_and_bad_values_name_the_field():
    assert FollowerConfig().max_accel == 0.0 and not FollowerConfig().accel_limited
    for bad in (-1.0, float("nan"), 1e4, "3"):
        with pytest.raises(ConfigError, match="FollowerConfig.max_accel"):
            FollowerConfig(max_accel=bad)


@pytest.mark.parametrize("dv,a_f", [(5.0, 3.0), (1.0, 3.0), (2.0, 2.0), (4.9, 10.0)])
def test_step_command_ramps_in_the_closed_form_number_of_steps(dv, a_f):
    v = torch.zeros(1, 2)
    target = torch.tensor([[dv * 0.6, -dv * 0.8]])              # |target| = dv
    n_expected = math.ceil(dv / (a_f * DT) - 1e-9)
    for k in range(1, n_expected + 3):
        v = limit_velocity_change(v, target, a_f * DT)
        speed = float(v.norm())
        assert speed == pytest.approx(min(k * a_f * DT, dv), abs=1e-5)
        assert float((v / max(speed, 1e-9) - target / dv).abs().max()) < 1e-5   # straight at the target
        if k < n_expected:
            assert speed < dv - 1e-6
    assert torch.allclose(v, target, atol=1e-6)


def test_env_followers_ramp_toward_a_constant_command():
    a_f, speed = 3.0, 5.0
    cfg = FormationEnvConfig(follower=FollowerConfig(max_accel=a_f), control=_residual_only(speed))
    env = FormationEnv(cfg, batch_size=[4], seed=1, leader_policy=ParkedLeader())
    ro = _constant_action_rollout(env, torch.tensor([-1.0, 0.0]), 25)          # straight back, away from the leader
    theta = ro["leader_pose"][:, 0, 2]
    direction = -torch.stack((torch.cos(theta), torch.sin(theta)), -1)          # -e_x of the parked leader
    vel = ro["next", "followers", "velocity"]                                   # [B, T, N, 2]
    k = torch.arange(1, 26, dtype=torch.float32)
    expected_speed = (k * a_f * DT).clamp(max=speed)                            # ceil(5 / 0.3) = 17 steps
    expected = expected_speed[None, :, None, None] * direction[:, None, None, :]
    assert torch.allclose(vel, expected.expand_as(vel), atol=1e-5)
    p0, p = ro["followers", "position"][:, 0], ro["next", "followers", "position"]
    assert torch.allclose(p, p0.unsqueeze(1) + DT * vel.cumsum(1), atol=1e-4)
    assert not ro["next", "done"].any()


def test_a_limit_that_never_binds_equals_the_paper_model():
    def run(follower):
        env = FormationEnv(FormationEnvConfig(follower=follower), batch_size=[16], seed=5,
                           leader_policy=PursuitLeader())
        g = torch.Generator().manual_seed(2)

        def policy(td):
            return td.set(("followers", "action"), torch.rand(16, 3, 2, generator=g) * 2 - 1)

        with torch.no_grad():
            return env.rollout(40, policy, break_when_any_done=False)

    off, loose = run(FollowerConfig()), run(FollowerConfig(max_accel=1000.0))   # |dv| <= 10.8 m/s < 100 m/s
    for key in (("next", "followers", "position"), ("next", "followers", "velocity"), ("next", "followers", "reward")):
        assert torch.allclose(off[key], loose[key], atol=1e-4)
    tight = run(FollowerConfig(max_accel=3.0))
    dv = (tight["next", "followers", "velocity"] - tight["followers", "velocity"]).norm(dim=-1)
    assert float(dv.max()) <= 3.0 * DT + 1e-5
    dv_off = (off["next", "followers", "velocity"] - off["followers", "velocity"]).norm(dim=-1)
    assert float(dv_off.max()) > 1.0                                             # the paper's model jumps


def test_actuator_limit_acts_on_the_motor_after_gain_and_lag():
    v_cmd = torch.tensor([[[5.0, 0.0], [0.0, -2.0]]])
    motor = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    gain = torch.tensor([[[1.1], [0.9]]])
    drift = torch.tensor([[0.3, -0.1]])
    a = dist.lag_coefficient(DT, 0.15)
    v, motor1 = dist.actuate(v_cmd, motor, gain, drift, None, a, max_change=0.3)
    lagged = motor + a * (gain * v_cmd - motor)                                   # (1 + 0.487 (5.5 - 1), 0), (0, -0.877)
    step = lagged - motor
    expected = motor + step * (0.3 / step.norm(dim=-1, keepdim=True)).clamp(max=1.0)
    assert torch.allclose(motor1, expected, atol=1e-6)
    assert torch.allclose((motor1 - motor).norm(dim=-1), torch.tensor([[0.3, 0.3]]), atol=1e-6)
    assert torch.allclose(v, motor1 + drift.unsqueeze(1), atol=1e-6)               # drift outside the actuator


def test_env_under_disturbances_limits_the_motor_and_passes_the_spec_check():
    cfg = FormationEnvConfig(follower=FollowerConfig(max_accel=2.0),
                             disturbance=DisturbanceConfig(lag_tau=0.15, gain_spread=0.1, drift_speed=0.3))
    env = FormationEnv(cfg, batch_size=[8], seed=3, leader_policy=PursuitLeader())
    check_env_specs(env)
    ro = _constant_action_rollout(env, torch.tensor([0.5, -0.5]), 30)
    motor0, motor1 = ro["followers", "motor_velocity"], ro["next", "followers", "motor_velocity"]
    assert float((motor1 - motor0).norm(dim=-1).max()) <= 2.0 * DT + 1e-5
    assert torch.allclose(ro["next", "followers", "velocity"], motor1 + ro["next", "drift"].unsqueeze(-2), atol=1e-5)


# ------------------------------------------------------------------ the follower law for a finite acceleration
def _close_offset(a_f, distance=1.0, steps=60, **control):
    """A follower ``distance`` behind its slot at rest, the leader parked: positions after each step (x only)."""
    from hhypidrl.control import hm_drl_command
    ctl = ControlConfig(feedback="sqrt", use_rl=False, **control)
    fol = FollowerConfig(max_accel=a_f)
    offsets = torch.tensor([[-2.0, 0.0]])
    p, v, z = torch.tensor([[[-2.0 + distance, 0.0]]]), torch.zeros(1, 1, 2), torch.zeros(1)
    xs = []
    for _ in range(steps):
        e = offsets.unsqueeze(0) - p
        out = hm_drl_command(error=e, error_rate=torch.zeros_like(e), leader_theta=z, leader_v=z, omega=z, alpha=z,
                             offsets=offsets, action=torch.zeros(1, 1, 2), dt=DT, control=ctl, follower=fol)
        v = limit_velocity_change(v, out["v_world"], a_f * DT)
        p = p + v * DT
        xs.append(float(p[0, 0, 0]) + 2.0)
    return torch.tensor(xs)


@pytest.mark.parametrize("a_f", [2.0, 3.0])
def test_sqrt_law_closes_a_1m_offset_in_near_minimum_time_without_overshoot(a_f):
    x = _close_offset(a_f)
    inside = (x.abs() < 0.01)
    settled = next(k for k in range(len(x)) if bool(inside[k:].all()))
    t_opt = 2 * math.sqrt(1.0 / a_f)                    # bang-bang from rest to rest: accelerate half, brake half
    assert (settled + 1) * DT <= 1.1 * t_opt
    assert float(x.min()) > -0.01                        # no overshoot beyond 1 cm


def test_sqrt_feedback_closed_form():
    """float32 against float64 closed forms: a few ulps of norm, sqrt and division, so rel 1e-5."""
    from hhypidrl.control import sqrt_feedback
    kp, a, dt = 5.0, 3.0, 0.1
    e = torch.tensor([[0.05, 0.0], [0.0, -0.5], [3.0, 4.0]])
    out = sqrt_feedback(e, kp, a, dt)
    linear = a / kp ** 2                                                       # 0.12 m
    assert torch.allclose(out[0], kp * e[0], rtol=1e-5)                        # inside the linear region
    assert float(out[1].norm()) == pytest.approx(math.sqrt(2 * a * (0.5 - linear / 2)), rel=1e-5)
    assert float(out[2].norm()) == pytest.approx(math.sqrt(2 * a * (5.0 - linear / 2)), rel=1e-5)
    assert torch.allclose(out[2] / out[2].norm(), e[2] / 5.0)                  # toward the slot
    at_edge = sqrt_feedback(torch.tensor([[linear, 0.0]]), kp, a, dt)          # both forms agree where they meet
    assert float(at_edge[0, 0]) == pytest.approx(kp * linear, rel=1e-5)
    tiny = sqrt_feedback(torch.tensor([[1e-3, 0.0]]), 50.0, a, dt)             # never past the slot in one step
    assert float(tiny[0, 0]) == pytest.approx(1e-3 / dt, rel=1e-5)


def test_sqrt_law_needs_an_acceleration_to_plan_with():
    with pytest.raises(ConfigError, match="feedback = 'sqrt'"):
        FormationEnvConfig(control=ControlConfig(feedback="sqrt"))
    FormationEnvConfig(control=ControlConfig(feedback="sqrt", law_accel=3.0))
    with pytest.raises(ConfigError, match="ControlConfig.feedback"):
        ControlConfig(feedback="square-root")
