"""The disturbance suite (SPEC §9): each part changes the dynamics as documented, all are off by default."""
import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from hhypidrl import disturbances as dist
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import (ConfigError, DisturbanceConfig, FormationEnvConfig, disturbance_preset)
from hhypidrl.envs import FormationEnv
from hhypidrl.geometry import wrap_angle

DT = 0.1
DISTURBANCE_KEYS = {"drift", "leader_history", "leader_sensed", ("followers", "gain"), ("followers", "motor_velocity")}


def _env(b=64, seed=3, **parts):
    return FormationEnv(FormationEnvConfig(disturbance=DisturbanceConfig(**parts)), batch_size=[b], seed=seed,
                        leader_policy=PursuitLeader())


def _first_step(env):
    td = env.reset()
    td.set(("followers", "action"), torch.zeros(*env.batch_size, env.n_followers, 2))
    nxt = env.step(td)["next"]
    return td, nxt, nxt["followers", "position"] - td["followers", "position"]


def _same(a, b):
    keys = set(a.keys(True, True))
    return keys == set(b.keys(True, True)) and all(torch.equal(a[k], b[k]) for k in keys)


def _rollout(env, steps=40):
    """A seeded rollout with random residual actions drawn from a fixed generator."""
    g = torch.Generator().manual_seed(7)

    def policy(td):
        return td.set(("followers", "action"), torch.rand(*env.batch_size, env.n_followers, 2, generator=g) * 2 - 1)

    with torch.no_grad():
        return env.rollout(steps, policy, break_when_any_done=False)


# ----------------------------------------------------------------------- config
def test_all_parts_off_by_default():
    d = FormationEnvConfig().disturbance
    assert d == DisturbanceConfig() == disturbance_preset("nominal")
    assert not (d.enabled or d.actuation_enabled or d.sensing_enabled)
    assert disturbance_preset("disturbed").actuation_enabled and disturbance_preset("disturbed").sensing_enabled


@pytest.mark.parametrize("field,value", [("lag_tau", -0.1), ("gain_spread", 1.0), ("velocity_noise", -1.0),
                                         ("drift_speed", float("nan")), ("leader_pos_noise", -0.01),
                                         ("leader_heading_noise", 4.0), ("leader_speed_noise", "x"),
                                         ("leader_delay", -1), ("leader_delay", 1.5)])
def test_bad_values_raise_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=f"DisturbanceConfig.{field}"):
        DisturbanceConfig(**{field: value})


def test_unknown_preset_and_key_raise():
    with pytest.raises(ConfigError, match="unknown disturbance preset"):
        disturbance_preset("stormy")
    with pytest.raises(ConfigError, match="wind"):
        FormationEnvConfig.from_dict({"disturbance": {"wind": 1.0}})


def test_env_config_round_trips_through_dict():
    cfg = FormationEnvConfig(disturbance=disturbance_preset("disturbed"))
    assert FormationEnvConfig.from_dict(cfg.to_dict()) == cfg
    assert FormationEnvConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "disturbance"}).disturbance \
        == DisturbanceConfig()


def test_nominal_rollout_is_bit_identical_and_has_no_extra_keys():
    a = _rollout(FormationEnv(batch_size=[8], seed=5, leader_policy=PursuitLeader()))
    b = _rollout(FormationEnv(FormationEnvConfig(disturbance=disturbance_preset("nominal")), batch_size=[8], seed=5,
                              leader_policy=PursuitLeader()))
    assert _same(a, b)
    keys = set(a.keys(True, True)) | set(a["next"].keys(True, True))
    assert not keys & DISTURBANCE_KEYS


# ----------------------------------------------------------------------- actuation
def test_lag_step_response_is_exact_first_order():
    tau, v = 0.15, torch.zeros(1, 1, 2)
    a = dist.lag_coefficient(DT, tau)
    for n in range(1, 8):
        v = dist.first_order_lag(v, torch.ones(1, 1, 2), a)
        assert torch.allclose(v, torch.full_like(v, 1 - math.exp(-n * DT / tau)), atol=1e-6)
    target = torch.randn(4, 3, 2)
    assert dist.first_order_lag(torch.randn(4, 3, 2), target, dist.lag_coefficient(DT, 0.0)) is target


def test_lag_scales_first_displacement_and_carries_state():
    _, _, d0 = _first_step(_env())
    env = _env(lag_tau=0.2)
    td, nxt, d = _first_step(env)
    a = 1 - math.exp(-DT / 0.2)
    assert torch.allclose(d, a * d0, atol=2e-5)
    assert torch.allclose(nxt["followers", "motor_velocity"], nxt["followers", "velocity"])
    assert torch.allclose(nxt["followers", "velocity"] * DT, d, atol=2e-5)


def test_gain_factor_scales_displacement_and_is_drawn_per_episode():
    _, _, d0 = _first_step(_env())
    env = _env(gain_spread=0.2)
    td, nxt, d = _first_step(env)
    g = td["followers", "gain"]
    assert g.shape == (64, 3, 1) and (g >= 0.8).all() and (g <= 1.2).all() and g.std() > 0.05
    assert torch.allclose(d, g * d0, atol=2e-5)
    assert torch.equal(nxt["followers", "gain"], g)
    mask = torch.zeros(64, 1, dtype=torch.bool)
    mask[:5] = True
    again = env.reset(nxt.clone().set("_reset", mask))
    assert torch.equal(again["followers", "gain"][5:], g[5:]) and not torch.equal(again["followers", "gain"][:5], g[:5])


def test_drift_adds_w_dt_of_fixed_speed_and_episode_direction():
    _, _, d0 = _first_step(_env())
    td, nxt, d = _first_step(_env(drift_speed=0.3))
    w = td["drift"]
    assert torch.allclose(w.norm(dim=-1), torch.full((64,), 0.3), atol=1e-6)
    assert torch.allclose(d - d0, (w * DT).unsqueeze(1).expand_as(d), atol=2e-5)
    assert torch.equal(nxt["drift"], w) and w[:, 0].std() > 0.1


def test_velocity_noise_has_the_documented_std():
    env0, env = _env(b=512), _env(b=512, velocity_noise=0.05)
    _, _, d0 = _first_step(env0)
    _, _, d = _first_step(env)
    n = (d - d0) / DT
    assert abs(float(n.mean())) < 0.005 and abs(float(n.std()) - 0.05) < 0.004


def test_disturbed_rollouts_are_reproducible_per_seed():
    cfg = FormationEnvConfig(disturbance=disturbance_preset("disturbed"))
    a, b, c = (_rollout(FormationEnv(cfg, batch_size=[4], seed=s, leader_policy=PursuitLeader())) for s in (1, 1, 2))
    assert _same(a, b)
    assert not torch.equal(a["next", "followers", "position"], c["next", "followers", "position"])


# ----------------------------------------------------------------------- leader sensing
def test_delay_shifts_the_sensed_leader_by_k_steps():
    k = 3
    ro = _rollout(_env(b=4, leader_delay=k), steps=30)
    pose, sensed = ro["next", "leader_pose"], ro["next", "leader_sensed"]
    v, omega = ro["next", "leader_speed"][..., 0], ro["next", "leader_omega"][..., 0]
    assert torch.equal(sensed[:, k:, :3], pose[:, :-k])
    assert torch.equal(sensed[:, k:, 3], v[:, :-k])
    assert torch.allclose(sensed[:, k:, 4], omega[:, :-k], atol=1e-5)
    assert torch.equal(sensed[:, :k - 1, :3], ro["leader_pose"][:, :1].expand(4, k - 1, 3))


def test_sensed_leader_drives_the_law_but_metrics_stay_true():
    ro0, ro = _rollout(_env(b=4), steps=20), _rollout(_env(b=4, leader_delay=2), steps=20)
    assert torch.equal(ro0["next", "followers", "desired_position"][:, 0], ro["next", "followers", "desired_position"][:, 0])
    assert not torch.allclose(ro0["next", "followers", "error"][:, 5:], ro["next", "followers", "error"][:, 5:])
    p, p_d = ro["next", "followers", "position"], ro["next", "followers", "desired_position"]
    assert torch.allclose(ro["next", "followers", "position_error"][..., 0], (p - p_d).norm(dim=-1), atol=1e-5)


def test_leader_noise_has_the_documented_std():
    ro = _rollout(_env(b=256, leader_pos_noise=0.02, leader_heading_noise=0.01, leader_speed_noise=0.05), steps=5)
    sensed, pose = ro["next", "leader_sensed"], ro["next", "leader_pose"]
    dv = sensed[..., 3] - ro["next", "leader_speed"][..., 0]
    for err, std in ((sensed[..., :2] - pose[..., :2], 0.02), (wrap_angle(sensed[..., 2] - pose[..., 2]), 0.01), (dv, 0.05)):
        assert abs(float(err.std()) - std) < 0.1 * std and abs(float(err.mean())) < 0.1 * std


def test_intent_broadcast_arrives_late_by_the_leader_delay():
    """With the intent feed-forward the leader's commanded step shares the message's link: at step ``t`` the
    followers move with the slot velocity of the command issued at ``t - k``, rotated by the heading sensed then
    (closed form: ``v e_x + (sin(w dt) J r + (cos(w dt) - 1) r) / dt``); before ``k`` steps nothing has arrived."""
    from hhypidrl.config import ControlConfig, FollowerConfig
    from hhypidrl.formations import named_offsets
    k, dt, wheelbase = 2, 0.1, 0.5
    cfg = FormationEnvConfig(control=ControlConfig(use_pd=False, use_rl=False, ff_source="intent"),
                             follower=FollowerConfig(max_speed=100.0), disturbance=DisturbanceConfig(leader_delay=k))
    env = FormationEnv(cfg, batch_size=[3], seed=5, leader_policy=PursuitLeader())
    assert "leader_intent_history" in env.observation_spec.keys()
    check_env_specs(env)
    ro = _rollout(env, steps=25)
    v_cmd = ro["next", "leader_speed"][..., 0].double()
    w_cmd = v_cmd * torch.tan(ro["next", "leader_steer"][..., 0].double()) / wheelbase
    theta = ro["leader_pose"][..., 2].double()
    r = torch.tensor(named_offsets("triangle"), dtype=torch.float64)
    vel = ro["next", "followers", "velocity"].double()
    assert vel[:, :k].abs().max() < 1e-6
    for t in range(k, 25):
        v, w, th = v_cmd[:, t - k, None, None], w_cmd[:, t - k, None, None], theta[:, t - k, None]
        jr = torch.stack((-r[:, 1], r[:, 0]), -1)
        local = torch.stack((v[..., 0].expand(3, 3), torch.zeros(3, 3, dtype=torch.float64)), -1)
        local = local + (torch.sin(w * dt) * jr + (torch.cos(w * dt) - 1.0) * r) / dt
        c, s = torch.cos(th), torch.sin(th)
        world = torch.stack((c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]), -1)
        assert torch.allclose(vel[:, t], world, atol=1e-4), t


def test_intent_without_sensing_or_backward_ff_adds_no_link_state():
    from hhypidrl.config import ControlConfig
    intent = FormationEnvConfig(control=ControlConfig(ff_source="intent"))
    assert "leader_intent_history" not in FormationEnv(intent, batch_size=[2]).observation_spec.keys()
    delayed = FormationEnvConfig(disturbance=DisturbanceConfig(leader_delay=1))
    assert "leader_intent_history" not in FormationEnv(delayed, batch_size=[2]).observation_spec.keys()


def test_disturbance_parts_recipe_splits_the_preset(tmp_path):
    from _recipes import load_recipe
    rec = load_recipe("disturbance_parts")
    p = rec.parts(disturbance_preset("disturbed"))
    assert list(p)[0] == "nominal" and p["all"] == disturbance_preset("disturbed")
    assert len(p) == 1 + 8 + 2 and p["all but leader_delay"].leader_delay == 0
    assert p["leader_delay = 1"] == DisturbanceConfig(leader_delay=1)
    out = rec.main(["--formations", "line", "--controllers", "ff+pd", "--leader", "pursuit", "--episodes", "3",
                    "--out", str(tmp_path)])
    rows = {r["part"]: r for r in out["rows"]}
    assert set(rows) == set(p) and rows["all"]["avg_pos_err"] > rows["nominal"]["avg_pos_err"]
    assert "| leader_delay = 1 |" in (tmp_path / "parts.md").read_text()
