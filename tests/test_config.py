import math

import pytest

from hhypidrl.config import (ConfigError, LeaderConfig, LeaderEnvConfig, LeaderRewardConfig, LeaderSACConfig,
                             WorldConfig)


def test_defaults_are_the_spec_values():
    w, r, s = WorldConfig(), LeaderConfig(), LeaderSACConfig()
    assert (w.width, w.height, w.dt, w.max_steps) == (20.0, 20.0, 0.1, 300)
    assert r.max_steer == pytest.approx(math.pi / 6) and r.max_steer_rate == pytest.approx(math.pi / 3)
    assert (r.max_speed, r.max_accel, r.wheelbase, r.target_radius) == (3.0, 2.0, 0.5, 0.5)
    assert (s.gamma, s.tau, s.actor_lr, s.critic_lr, s.alpha, s.batch_size, s.buffer_size) == \
        (0.99, 0.005, 1e-3, 1e-3, 0.3, 256, 800_000)
    assert not s.learn_alpha
    assert LeaderRewardConfig().mode == "paper"


@pytest.mark.parametrize("cls, field, value, needle", [
    (WorldConfig, "dt", 0.0, "WorldConfig.dt = 0.0 is outside the allowed range (0.0, 1.0]"),
    (WorldConfig, "max_steps", 0, "WorldConfig.max_steps = 0 is outside the allowed range [1, inf)"),
    (LeaderConfig, "max_speed", -1.0, "LeaderConfig.max_speed"),
    (LeaderSACConfig, "tau", 1.5, "LeaderSACConfig.tau = 1.5"),
    (LeaderRewardConfig, "mode", "shaped", "must be one of ('paper', 'potential')"),
])
def test_out_of_range_values_name_field_and_range(cls, field, value, needle):
    with pytest.raises(ConfigError) as err:
        cls(**{field: value})
    assert needle in str(err.value)


def test_type_errors_and_nan():
    with pytest.raises(ConfigError, match="WorldConfig.max_steps must be an int"):
        WorldConfig(max_steps=3.5)
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ConfigError, match="LeaderConfig.max_speed must be a finite number"):
            LeaderConfig(max_speed=bad)
    with pytest.raises(ConfigError, match=r"LeaderConfig.max_speed = 1e\+30 is outside the allowed range \[0.001, 1000000.0\]"):
        LeaderConfig(max_speed=1e30)
    with pytest.raises(ConfigError, match="must be a bool"):
        LeaderSACConfig(learn_alpha="yes")


def test_cross_field_checks():
    with pytest.raises(ConfigError, match="multiple of num_envs"):
        LeaderSACConfig(num_envs=8, frames_per_batch=60)
    with pytest.raises(ConfigError, match="speed_band_low"):
        LeaderRewardConfig(speed_band_low=0.9, speed_band_high=0.5)
    with pytest.raises(ConfigError, match="min_start_target_dist"):
        LeaderEnvConfig(robot=LeaderConfig(min_start_target_dist=30.0))


def test_round_trip_and_unknown_keys():
    cfg = LeaderEnvConfig(reward=LeaderRewardConfig(mode="potential"))
    assert LeaderEnvConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="has no field"):
        LeaderEnvConfig.from_dict({"world": {"widht": 10.0}})
    with pytest.raises(ConfigError, match="has no field"):
        LeaderSACConfig().replace(batchsize=3)
    assert LeaderSACConfig().replace(num_envs=4, frames_per_batch=16).num_envs == 4


def test_dotted_overrides():
    from hhypidrl.config import ControlConfig, FormationEnvConfig
    from hhypidrl.config.base import with_overrides
    cfg = with_overrides(FormationEnvConfig(), {"control.ff_signs": "paper", "world.dt": 0.05, "success_window": 0.5})
    assert cfg.control.ff_signs == "paper" and cfg.world.dt == 0.05 and cfg.success_window == 0.5
    assert cfg.control.kp == ControlConfig().kp
    with pytest.raises(ConfigError, match="no field"):
        with_overrides(FormationEnvConfig(), {"control.kpp": 1.0})
    with pytest.raises(ConfigError, match="no nested config"):
        with_overrides(FormationEnvConfig(), {"success_window.x": 1.0})
    with pytest.raises(ConfigError, match="ControlConfig.kp"):
        with_overrides(FormationEnvConfig(), {"control.kp": -1.0})
