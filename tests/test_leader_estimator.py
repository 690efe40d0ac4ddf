"""Leader-state estimation over the link (issue 20 item 1): closed forms of the leader's discrete model, the
estimate inside the env against the true leader, and the EKF's error against its own covariance."""
from __future__ import annotations

import math

import pytest
import torch

from hhypidrl import leader_estimator as est
from hhypidrl.config import ConfigError, ControlConfig, DisturbanceConfig, FormationEnvConfig
from hhypidrl.envs.formation import FormationEnv
from hhypidrl.kinematics import ackermann_step, yaw_rate

DT = 0.1


def _euler_closed_form(x0, y0, th0, v, omega, steps):
    """The discrete model under a constant command, summed in float64 by hand."""
    x, y = x0, y0
    for i in range(steps):
        x += v * math.cos(th0 + i * omega * DT) * DT
        y += v * math.sin(th0 + i * omega * DT) * DT
    th = th0 + steps * omega * DT
    return x, y, math.atan2(math.sin(th), math.cos(th))


@pytest.mark.parametrize("steps", [0, 1, 3, 6])
@pytest.mark.parametrize("omega", [0.0, 0.8, -1.7])
def test_roll_forward_matches_the_closed_form(steps, omega):
    pose = torch.tensor([[3.0, 4.0, 2.9]])
    cmd = torch.tensor([[2.5, omega]])
    got = est.roll_forward(pose, cmd, steps, DT)[0].tolist()
    want = _euler_closed_form(3.0, 4.0, 2.9, 2.5, omega, steps)
    assert got == pytest.approx(want, abs=1e-5)


def _drive(accel_cmd: float, steer_cmd: float, steps: int):
    """True Ackermann trajectory from rest (env kinematics) and the command ``(v', omega')`` of each step."""
    x, y, th, v, phi = (torch.tensor([5.0]), torch.tensor([6.0]), torch.tensor([0.4]), torch.zeros(1),
                        torch.zeros(1))
    poses, cmds = [torch.stack((x, y, th), -1)], []
    for _ in range(steps):
        x, y, th, v, phi = ackermann_step(x, y, th, v, phi, torch.tensor([accel_cmd]), torch.tensor([steer_cmd]),
                                          dt=DT, wheelbase=0.5, max_speed=3.0, max_accel=2.0, max_steer=math.pi / 6,
                                          max_steer_rate=math.pi / 3)
        poses.append(torch.stack((x, y, th), -1))
        cmds.append(torch.stack((v, yaw_rate(v, phi, 0.5)), -1))
    return poses, cmds


@pytest.mark.parametrize("k", range(1, 7))
@pytest.mark.parametrize("steer", [0.0, 0.6])
def test_prediction_is_exact_once_the_command_is_constant(k, steer):
    """Straight line and steady circle: after the speed and steering settle, the received pose of ``k`` steps
    ago rolled ahead with the command received with it is the leader now."""
    poses, cmds = _drive(1.0, steer, 40)
    for t in range(30, 40):
        got = est.roll_forward(poses[t - k], cmds[t - k], k, DT)
        assert torch.allclose(got, poses[t], atol=2e-5), (k, t)


def test_one_step_prediction_is_exact_while_the_command_changes():
    poses, cmds = _drive(1.0, 0.8, 25)
    for t in range(1, 25):
        assert torch.allclose(est.roll_forward(poses[t - 1], cmds[t - 1], 1, DT), poses[t], atol=2e-5)
    late = max(float((est.roll_forward(poses[t - 3], cmds[t - 3], 3, DT) - poses[t])[0, :2].norm())
               for t in range(3, 12))
    assert late > 1e-3, "a held command cannot follow a changing one: k = 3 is not exact while steering ramps"


def _env(estimator: str, delay: int, noise: float = 0.0, batch: int = 8, **control) -> FormationEnv:
    cfg = FormationEnvConfig()
    dist = DisturbanceConfig(leader_delay=delay, leader_pos_noise=noise, leader_heading_noise=noise / 4)
    return FormationEnv(cfg.replace(disturbance=dist, control=cfg.control.replace(
        leader_estimator=estimator, ff_source="intent", **control)), batch_size=[batch], seed=3)


def _run(env: FormationEnv, steps: int):
    td = env.reset()
    out = []
    for _ in range(steps):
        td["followers", "action"] = torch.zeros(env.batch_size[0], env.n_followers, 2)
        td = env.step(td)["next"]
        out.append(td)
    return out


@pytest.mark.parametrize("estimator", ["predict", "kalman"])
def test_env_estimate_with_one_step_delay_and_no_noise_is_the_leader(estimator):
    steps = _run(_env(estimator, 1), 40)
    alive = ~steps[-1]["done"].squeeze(-1)
    assert alive.any()
    for td in steps[1:]:
        ok = ~td["done"].squeeze(-1)
        err = (td["leader_sensed"][ok, :3] - td["leader_pose"][ok]).abs().max()
        assert err < 1e-5
        assert torch.allclose(td["leader_sensed"][ok, 3], td["leader_speed"][ok, 0], atol=1e-5)
    raw = _run(_env("none", 1), 40)
    lag = max(float((td["leader_sensed"][:, :2] - td["leader_pose"][:, :2]).norm(dim=-1).max()) for td in raw[5:])
    assert lag > 0.1, "without the estimator the one-step delay shows"


def test_estimator_with_no_delay_and_no_noise_is_a_no_op():
    """``k = 0``: what the followers see is what they saw without the estimator (positions to float rounding)."""
    for est_name in ("predict", "kalman"):
        a, b = _run(_env("none", 0, noise=1e-9), 30), _run(_env(est_name, 0, noise=1e-9), 30)
        for ta, tb in zip(a, b):
            assert torch.allclose(ta["followers", "position"], tb["followers", "position"], atol=1e-4)
            assert torch.allclose(ta["leader_sensed"][:, :4], tb["leader_sensed"][:, :4], atol=1e-4)


def test_estimator_without_sensing_disturbances_changes_nothing():
    cfg = FormationEnvConfig()
    plain = FormationEnv(cfg, batch_size=[4], seed=1)
    with_est = FormationEnv(cfg.replace(control=cfg.control.replace(leader_estimator="kalman")), batch_size=[4],
                            seed=1)
    assert "leader_filter_mean" not in with_est.observation_spec.keys()
    for ta, tb in zip(_run(plain, 20), _run(with_est, 20)):
        assert torch.equal(ta["followers", "position"], tb["followers", "position"])


def test_kalman_error_falls_as_its_own_covariance_says():
    """A noisy straight drive, 4 000 independent worlds: the filter's empirical error variance per axis matches
    the covariance it reports. The sample variance of ``n = 4 000`` errors has a relative standard deviation of
    ``sqrt(2 / n) = 2.2 %``; 12 % leaves room for that and the linearisation. And it falls: later estimates are
    better than the first message."""
    n, steps, pos_std, head_std = 4000, 40, 0.05, 0.01
    gen = torch.Generator().manual_seed(0)
    r = est.noise_covariance(pos_std, head_std, torch.zeros(()))
    q = torch.zeros(3, 3)
    truth = torch.tensor([[2.0, 3.0, 0.3]]).expand(n, 3)
    cmd = torch.tensor([[2.0, 0.0]]).expand(n, 2)
    std = torch.tensor([pos_std, pos_std, head_std])

    def measure(pose):
        return pose + torch.randn(n, 3, generator=gen) * std

    mean, cov = est.kalman_init(measure(truth), r)
    first_var = (mean - truth).var(0)
    for _ in range(steps):
        truth = est.pose_step(truth, cmd, DT)
        mean, cov = est.kalman_step(mean, cov, cmd, measure(truth), DT, q, r)
    err = mean - truth
    empirical = err.pow(2).mean(0)
    reported = cov.diagonal(dim1=-2, dim2=-1).mean(0)
    assert torch.allclose(empirical, reported, rtol=0.12)
    assert (empirical < first_var / 5).all()


def test_bad_estimator_names_the_field():
    with pytest.raises(ConfigError, match="leader_estimator"):
        ControlConfig(leader_estimator="ukf")
    with pytest.raises(ConfigError, match="kalman_pos_std"):
        ControlConfig(kalman_pos_std=0.0)


@pytest.mark.parametrize("k", [2, 4])
def test_leader_plan_makes_the_delayed_estimate_exact(k):
    """With the leader's broadcast plan (its own deterministic policy rolled ahead) the estimate over a ``k``-step
    delay is the leader itself once the first plan has arrived; holding the newest command is not."""
    steps = _run(_env("predict", k, leader_plan=True), 40)
    for t, td in enumerate(steps):
        ok = ~td["done"].squeeze(-1)
        if t >= k and ok.any():
            err = (td["leader_sensed"][ok, :2] - td["leader_pose"][ok, :2]).norm(dim=-1).max()
            assert err < 1e-4, (t, float(err))
    held = _run(_env("predict", k), 40)
    worst = max(float((td["leader_sensed"][:, :2] - td["leader_pose"][:, :2]).norm(dim=-1).max()) for td in held[k:])
    assert worst > 1e-2
