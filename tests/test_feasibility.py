"""Formation feasibility of the leader's motion (issue 12): closed forms, the action limit, the transforms."""
import math

import pytest
import torch
from torchrl.envs import Compose
from torchrl.envs.utils import check_env_specs

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import (ConfigError, FeasibilityConfig, FormationConfig, FormationEnvConfig, LeaderConfig,
                             LeaderEnvConfig, WorldConfig)
from hhypidrl.envs import AckermannNavEnv, FormationEnv, make_leader_env
from hhypidrl.envs._reset_merge import RowMergeTransformedEnv
from hhypidrl.feasibility import (curvature_interval, least_speed_factor, limit_features, limit_leader_action,
                                  slot_speeds, speed_factor, steering_interval, yaw_rate_interval)
from hhypidrl.follower_eval import ZeroResidual
from hhypidrl.formations import named_offsets
from hhypidrl.transforms import FeasibilityObservation, LeaderFeasibility, LeaderObservationNorm

ROBOT, DT = LeaderConfig(), WorldConfig().dt
TRI = torch.tensor(named_offsets("triangle"))


def test_one_slot_on_the_axis_closed_form():
    """Slot ``(-d, 0)``: speed^2 = v^2 + omega^2 d^2, so |omega| <= sqrt(s^2 - v^2) / d; none above v = s."""
    d, s = 3.0, 5.0
    v = torch.tensor([0.0, 2.0, 4.0, 5.0, 6.0])
    lo, hi = yaw_rate_interval(v, torch.tensor([[-d, 0.0]]), s)
    expect = torch.tensor([math.sqrt(max(s * s - x * x, 0.0)) / d for x in v.tolist()])
    torch.testing.assert_close(hi[:4], expect[:4])
    torch.testing.assert_close(lo[:4], -expect[:4])
    assert lo[4] > hi[4]                                    # v > s: no yaw rate keeps the slot slow enough
    # the same slot ahead of the leader: the same interval
    torch.testing.assert_close(yaw_rate_interval(v[:4], torch.tensor([[d, 0.0]]), s)[1], expect[:4])


def test_lateral_slot_closed_form():
    """Slot ``(0, Y)``: speed = |v - omega Y|, so omega in [(v - s) / Y, (v + s) / Y], even for v > s."""
    v, y, s = torch.tensor([1.0, 7.0]), 2.0, 5.0
    lo, hi = yaw_rate_interval(v, torch.tensor([[0.0, y]]), s)
    torch.testing.assert_close(lo, (v - s) / y)
    torch.testing.assert_close(hi, (v + s) / y)


def test_symmetric_slots_closed_form():
    """Slots ``(X, +-Y)``: the interval is symmetric, +-(sqrt(|r|^2 s^2 - v^2 X^2) - v |Y|) / |r|^2."""
    x, y, s = -3.0, 1.5, 4.86
    r = torch.tensor([[x, y], [x, -y]])
    v = torch.tensor([0.5, 1.5, 2.4, 3.0])
    lo, hi = yaw_rate_interval(v, r, s)
    a = x * x + y * y
    expect = torch.tensor([(math.sqrt(a * s * s - (u * x) ** 2) - u * abs(y)) / a for u in v.tolist()])
    torch.testing.assert_close(hi, expect)
    torch.testing.assert_close(lo, -expect)
    # at the ends of the interval the fastest slot is exactly at s
    fastest = slot_speeds(torch.cat((v, v)), torch.cat((lo, hi)), r).amax(-1)
    torch.testing.assert_close(fastest, torch.full_like(fastest, s))


def test_interval_matches_brute_force_on_random_formations():
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        n = int(torch.randint(1, 7, (1,), generator=g))
        r = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([12.0, 8.0]) - torch.tensor([8.0, 4.0])
        v = torch.rand(8, generator=g, dtype=torch.float64) * 6.0
        s = 4.0
        lo, hi = yaw_rate_interval(v, r, s)
        omega = torch.linspace(-6.0, 6.0, 4001, dtype=torch.float64)
        ok = slot_speeds(v.unsqueeze(-1).expand(-1, omega.numel()), omega.expand(v.numel(), -1), r).amax(-1) <= s
        inside = (omega >= lo.unsqueeze(-1)) & (omega <= hi.unsqueeze(-1))
        margin = 1e-6 + torch.minimum((omega - lo.unsqueeze(-1)).abs(), (omega - hi.unsqueeze(-1)).abs())
        assert ((ok == inside) | (margin < 1e-3)).all()


def test_least_speed_factor_is_the_grid_minimum():
    g = torch.Generator().manual_seed(2)
    for _ in range(30):
        n = int(torch.randint(1, 7, (1,), generator=g))
        r = torch.rand(n, 2, generator=g, dtype=torch.float64) * 10.0 - 5.0
        k_lo = torch.rand(4, generator=g, dtype=torch.float64) * 2.4 - 1.2
        k_hi = k_lo + torch.rand(4, generator=g, dtype=torch.float64) * 1.0
        g_min, k_best = least_speed_factor(k_lo, k_hi, r)
        grid = k_lo.unsqueeze(-1) + (k_hi - k_lo).unsqueeze(-1) * torch.linspace(0, 1, 20001, dtype=torch.float64)
        brute = speed_factor(grid, r).amin(-1)
        assert (g_min <= brute + 1e-12).all()                       # never above a point of the interval
        assert (g_min >= brute - 1e-3).all()                        # the grid misses a kink by <= slope x step
        torch.testing.assert_close(speed_factor(k_best, r), g_min)
        assert ((k_best >= k_lo) & (k_best <= k_hi)).all()


def test_curvature_and_steering_interval_triangle_values():
    """Triangle, s = 0.9 * 5.4: full lock allowed at rest and at 1 m/s, +-0.125 rad at 3 m/s (yaw rate / v)."""
    s = 0.9 * 5.4
    v = torch.tensor([0.0, 1.0, 3.0])
    phi_lo, phi_hi = steering_interval(v, TRI, s, ROBOT)
    assert phi_hi[:2].tolist() == pytest.approx([ROBOT.max_steer] * 2)
    k_lo, k_hi = curvature_interval(v[2:], TRI, s)
    w_lo, w_hi = yaw_rate_interval(v[2:], TRI, s)
    torch.testing.assert_close(k_hi, w_hi / 3.0)
    assert phi_hi[2].item() == pytest.approx(math.atan(ROBOT.wheelbase * k_hi.item()))
    assert phi_hi[2].item() == pytest.approx(0.1248, abs=1e-3) and phi_lo[2].item() == pytest.approx(-0.1248, abs=1e-3)
    feats = limit_features(v, torch.tensor([0.1, 0.2, 0.1]), TRI, s, ROBOT)
    assert feats.shape == (3, 3)
    torch.testing.assert_close(feats[:, 0], torch.tensor([0.1, 0.2, 0.1]) / ROBOT.max_steer)
    torch.testing.assert_close(feats[:, 2], phi_hi / ROBOT.max_steer)


def _step_result(action, v, phi):
    """Speed and yaw rate after the leader's step under ``action`` (the env's own formulas)."""
    a, d = action.clamp(-1, 1).unbind(-1)
    v1 = (v + a * ROBOT.max_accel * DT).clamp(0, ROBOT.max_speed)
    dphi = ROBOT.max_steer_rate * DT
    phi1 = (phi + (d * ROBOT.max_steer - phi).clamp(-dphi, dphi)).clamp(-ROBOT.max_steer, ROBOT.max_steer)
    return v1, phi1, v1 * torch.tan(phi1) / ROBOT.wheelbase


@pytest.mark.parametrize("gives_way", ["steering", "speed"])
def test_limit_is_identity_on_feasible_commands_and_binds_otherwise(gives_way):
    s = 0.9 * 5.4
    v, phi = torch.tensor([0.5, 3.0, 3.0, 1.0]), torch.tensor([0.0, 0.0, 0.1, 0.5])
    action = torch.tensor([[0.3, 0.2], [0.0, 0.05], [1.0, 1.0], [1.0, 1.0]])
    out = limit_leader_action(action, v, phi, TRI, max_slot_speed=s, robot=ROBOT, dt=DT, gives_way=gives_way)
    assert torch.equal(out[:2], action[:2])                         # feasible: returned as given
    v1, phi1, w1 = _step_result(out, v, phi)
    assert (slot_speeds(v1, w1, TRI).amax(-1) <= s * (1 + 1e-5)).all()
    assert not torch.equal(out[2:], action[2:])
    if gives_way == "speed":
        assert out[3, 1] == action[3, 1] and v1[3] < _step_result(action, v, phi)[0][3]  # the speed gives way
        assert out[2, 0] == -1.0 and out[2, 1] < action[2, 1]      # braking at a_max is not enough: steering too
    else:
        assert out[2, 0] == action[2, 0] and out[2, 1] < action[2, 1]   # 3 m/s kept, steering gives way


def _random_actions(steps, worlds, g):
    """Piecewise-constant random commands (held 1-20 steps), biased to speed up, with full steering often."""
    out = torch.empty(steps, worlds, 2)
    t = 0
    while t < steps:
        hold = int(torch.randint(1, 21, (1,), generator=g))
        a = torch.rand(worlds, generator=g) * 1.5 - 0.5
        d = torch.rand(worlds, generator=g) * 2 - 1
        d = torch.where(torch.rand(worlds, generator=g) < 0.4, d.sign(), d)
        out[t:t + hold] = torch.stack((a, d), -1)
        t += hold
    return out


class _Replay:
    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td["action"] = self.actions[min(self.t, self.actions.shape[0] - 1)].clone()
        self.t += 1
        return td


def _realised_slot_speed_share(env, actions, offsets, s):
    ro = env.rollout(actions.shape[0], _Replay(actions), break_when_any_done=False)
    v1, phi1 = ro["next", "speed"][..., 0], ro["next", "steer"][..., 0]
    omega = v1 * torch.tan(phi1) / ROBOT.wheelbase
    th0, th1 = ro["pose"][..., 2], ro["next", "pose"][..., 2]
    dtheta = torch.remainder(th1 - th0 + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(dtheta / DT, omega, atol=1e-4, rtol=1e-4)   # the yaw rate the step realised
    fastest = slot_speeds(v1, omega, offsets).amax(-1)
    return (fastest > s * (1 + 1e-5)).float().mean().item(), (fastest > s).float().mean().item()


@pytest.mark.parametrize("gives_way", ["steering", "speed"])
def test_property_random_formations_and_actions(gives_way):
    """Random formations (any N in 1..6, any offsets), random kappa, random held commands, 16 worlds x 150 steps
    each, episodes restarting as they end. Measured (this test's seeds, printed with -s): 0.0 % of steps have a
    slot faster than kappa v_f,max in both modes, also counted strictly (no rounding tolerance); without the
    limit the same commands exceed it on 66 % of steps. Bound asserted: 1 %."""
    g = torch.Generator().manual_seed(12)
    shares, strict, unlimited = [], [], []
    for _ in range(10):
        n = int(torch.randint(1, 7, (1,), generator=g))
        offsets = torch.rand(n, 2, generator=g) * torch.tensor([12.0, 8.0]) - torch.tensor([9.0, 4.0])
        kappa = float(torch.rand(1, generator=g)) * 0.7 + 0.3
        cfg = FeasibilityConfig(enabled=True, kappa=kappa, gives_way=gives_way)
        s = cfg.max_slot_speed
        actions = _random_actions(150, 16, g)
        seed = int(torch.randint(0, 1000, (1,), generator=g))
        base = AckermannNavEnv(batch_size=[16], seed=seed)
        env = RowMergeTransformedEnv(AckermannNavEnv(batch_size=[16], seed=seed),
                                     Compose(LeaderObservationNorm(), LeaderFeasibility(cfg, offsets=offsets)))
        share, share_strict = _realised_slot_speed_share(env, actions, offsets, s)
        shares.append(share)
        strict.append(share_strict)
        unlimited.append(_realised_slot_speed_share(base, actions, offsets, s)[0])
    mean = sum(shares) / len(shares)
    print(f"\n[{gives_way}] share of steps with a slot above kappa v_f,max: {100 * mean:.3f} % "
          f"(strictly above, no rounding tolerance: {100 * sum(strict) / len(strict):.3f} %; "
          f"same commands without the limit: {100 * sum(unlimited) / len(unlimited):.1f} %)")
    assert max(shares) <= 0.01 and max(strict) <= 0.01
    assert sum(unlimited) / len(unlimited) > 0.1                   # the commands do ask for infeasible motion


def test_leader_env_stack_off_by_default_and_on():
    off = make_leader_env(num_envs=2)
    assert not any(isinstance(t, (LeaderFeasibility, FeasibilityObservation)) for t in off.transform)
    cfg = LeaderEnvConfig(feasibility=FeasibilityConfig(enabled=True, observe=True))
    on = make_leader_env(cfg, num_envs=3)
    check_env_specs(on)
    td = on.reset()
    assert td["observation"].shape == (3, 11)
    torch.testing.assert_close(td["observation"][:, 8:], torch.tensor([[0.0, -1.0, 1.0]] * 3))  # at rest: any angle
    td["action"] = torch.ones(3, 2)
    out = on.step(td)
    assert torch.equal(out["action"], torch.ones(3, 2))            # the policy's action is what the collector keeps


def test_non_binding_limit_changes_nothing():
    """A limit that never binds (v_f,max = 1000) gives bit-identical leader episodes and formation episodes."""
    loose = FeasibilityConfig(enabled=True, follower_max_speed=1000.0)
    leader, zero = PursuitLeader(), ZeroResidual((4, 3, 2))
    ro = [make_leader_env(LeaderEnvConfig(feasibility=f), num_envs=4, seed=3).rollout(80, leader)
          for f in (FeasibilityConfig(), loose)]
    assert torch.equal(ro[0]["next", "pose"], ro[1]["next", "pose"])
    fro = [FormationEnv(FormationEnvConfig(feasibility=f), batch_size=[4], seed=3,
                        leader_policy=leader).rollout(80, zero) for f in (FeasibilityConfig(), loose)]
    assert torch.equal(fro[0]["next", "followers", "position"], fro[1]["next", "followers", "position"])


def test_formation_env_leader_respects_the_limit_of_its_formation():
    feas = FeasibilityConfig(enabled=True, kappa=0.8, formation=FormationConfig(name="line"))
    env = FormationEnv(FormationEnvConfig(formation=FormationConfig(name="line"), feasibility=feas), batch_size=[32],
                       seed=0, leader_policy=PursuitLeader())
    zero = ZeroResidual((32, 3, 2))
    ro = env.rollout(120, zero, break_when_any_done=False)
    v1, phi1 = ro["next", "leader_speed"][..., 0], ro["next", "leader_steer"][..., 0]
    fastest = slot_speeds(v1, v1 * torch.tan(phi1) / ROBOT.wheelbase, env.offsets).amax(-1)
    assert (fastest <= feas.max_slot_speed * (1 + 1e-5)).all()
    free = FormationEnv(FormationEnvConfig(formation=FormationConfig(name="line")), batch_size=[32], seed=0,
                        leader_policy=PursuitLeader()).rollout(120, zero, break_when_any_done=False)
    v1, phi1 = free["next", "leader_speed"][..., 0], free["next", "leader_steer"][..., 0]
    assert (slot_speeds(v1, v1 * torch.tan(phi1) / ROBOT.wheelbase, env.offsets).amax(-1) > 6.0).any()


def test_config_validation():
    for bad, needle in [(dict(kappa=0.0), "FeasibilityConfig.kappa"), (dict(kappa=1.5), "FeasibilityConfig.kappa"),
                        (dict(gives_way="both"), "FeasibilityConfig.gives_way"),
                        (dict(observe=True), "needs enabled = True"),
                        (dict(follower_max_speed=0.0), "FeasibilityConfig.follower_max_speed")]:
        with pytest.raises(ConfigError, match=needle):
            FeasibilityConfig(**bad)
    assert not FeasibilityConfig().enabled and not LeaderEnvConfig().feasibility.enabled
    assert not FormationEnvConfig().feasibility.enabled
    cfg = LeaderEnvConfig(feasibility=FeasibilityConfig(enabled=True, formation=FormationConfig(offsets=((-2, 0),))))
    assert LeaderEnvConfig.from_dict(cfg.to_dict()) == cfg
