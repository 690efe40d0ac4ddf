"""The Gymnasium front doors: checker, spaces, seeding, equivalence with the TorchRL envs, autoreset, render."""
import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import hhypidrl  # noqa: F401  (registers the ids)
from hhypidrl.config import ConfigError, LeaderEnvConfig, WorldConfig
from hhypidrl.config.disturbance import DISTURBANCE_PRESETS
from hhypidrl.envs import make_formation_env, make_leader_env
from hhypidrl.gym import FORMATION_ID, LEADER_NAV_ID
from hhypidrl.gym.formation import FormationVectorEnv, formation_config
from hhypidrl.gym.leader import LeaderNavVectorEnv

SHORT = {"world": {"max_steps": 3}}          # episodes of 3 steps: truncation and autoreset in a few steps


def test_registration_records_entry_points_only():
    code = ("import sys, gymnasium, hhypidrl; "
            "assert 'hhypidrl/LeaderNav-v0' in gymnasium.registry and 'hhypidrl/Formation-v0' in gymnasium.registry; "
            "assert 'hhypidrl.gym.leader' not in sys.modules and 'hhypidrl.gym.formation' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("env_id", [LEADER_NAV_ID, FORMATION_ID])
def test_gymnasium_check_env_passes(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    if env_id == LEADER_NAV_ID:
        assert messages == []
    else:   # the follower observation is unbounded (positions are not confined to the region)
        assert all("infinity" in m for m in messages)


def test_leader_observation_bounds_by_hand():
    space = gym.make(LEADER_NAV_ID).observation_space
    s = 3.0 * 0.1                                          # one step at v_max past a border
    low = [-s / 39, -s / 39, -1, 0, (2 - 20 - s) / 20, (2 - 20 - s) / 20, 0, -1]
    high = [20.3 / 39, 20.3 / 39, 1, 1, 18.3 / 20, 18.3 / 20, math.hypot(18.3, 18.3) / math.hypot(20, 20), 1]
    np.testing.assert_allclose(space.low, low, atol=2e-5)
    np.testing.assert_allclose(space.high, high, atol=2e-5)
    assert space.shape == (8,) and space.dtype == np.float32


def test_leader_episode_equals_torchrl_env():
    """The Gymnasium env is the TorchRL env: same seed, same actions -> same observations and rewards."""
    env = gym.make(LEADER_NAV_ID)
    obs, info = env.reset(seed=7)
    ref = make_leader_env(num_envs=1, seed=7)
    td = ref.reset()
    np.testing.assert_array_equal(obs, td["observation"][0].numpy())
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        td["action"] = torch.from_numpy(a)[None]
        out = ref.step(td)["next"]
        np.testing.assert_array_equal(obs, out["observation"][0].numpy())
        assert reward == pytest.approx(float(out["reward"]), abs=1e-6)
        assert reward == pytest.approx(sum(info["reward_terms"].values()), rel=1e-5, abs=1e-4)
        assert terminated == bool(out["terminated"]) and truncated == bool(out["truncated"])
        if terminated or truncated:
            break
        td = out


def test_leader_seeding_and_unseeded_resets():
    env = gym.make(LEADER_NAV_ID)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    d, _ = env.reset()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(c, d)


def test_leader_truncation_and_outside_flag():
    env = gym.make(LEADER_NAV_ID, config=SHORT)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(3)]   # at rest: never reaches, never leaves
    assert flags == [(False, False), (False, False), (False, True)]
    # full throttle straight ahead from the region's edge: out within a few steps
    cfg = LeaderEnvConfig(world=WorldConfig(max_steps=300))
    env = gym.make(LEADER_NAV_ID, config=cfg)
    env.reset(seed=0)
    base = env.unwrapped.torchrl_env
    td = env.unwrapped.driver.td
    td["pose"] = torch.tensor([[19.5, 10.0, 0.0]])                     # heading +x, 0.5 m from the border
    td["target"] = torch.tensor([[5.0, 10.0]])
    for t in range(20):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["outside"] and not info["reached"]
    assert env.unwrapped.driver.td["pose"][0, 0] > 20.0
    assert base.batch_size == torch.Size([1])


def test_leader_render_draws_target_in_gold():
    env = gym.make(LEADER_NAV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    renderer = env.unwrapped._renderer
    target = env.unwrapped.driver.td["target"][0].numpy()
    x, y = renderer.target.axes.transData.transform(target)
    px = frame[int(round(400 - y)), int(round(x))].astype(int)
    gold_on_white = 0.8 * np.array([255, 215, 0]) + 0.2 * 255               # alpha 0.8 over white
    assert np.abs(px - gold_on_white).max() <= 3
    env.step(np.array([1.0, 0.0], np.float32))
    assert not np.array_equal(env.render(), frame)
    plain = gym.make(LEADER_NAV_ID)
    plain.reset(seed=0)
    assert plain.render() is None                                            # no render_mode: nothing drawn


def test_make_vec_is_one_batched_env_with_next_step_autoreset():
    venv = gym.make_vec(LEADER_NAV_ID, num_envs=5, config=SHORT)
    assert isinstance(venv, LeaderNavVectorEnv) and venv.torchrl_env.batch_size == torch.Size([5])
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = venv.reset(seed=11)
    np.testing.assert_array_equal(obs, make_leader_env(num_envs=5, seed=11).reset()["observation"].numpy())
    zero = np.zeros((5, 2), np.float32)
    for t in range(3):
        obs, reward, terminated, truncated, info = venv.step(zero)
    assert truncated.all() and not terminated.any() and (reward != 0).all()
    last = obs
    obs, reward, terminated, truncated, info = venv.step(zero)           # the autoreset step
    assert (reward == 0).all() and not terminated.any() and not truncated.any()
    assert not np.array_equal(obs, last)
    assert (obs[:, 3] == 0).all()                                            # fresh worlds start at rest
    assert all((info["reward_terms"][k] == 0).all() for k in ("dist", "align", "speed"))
    flags = [venv.step(zero)[3].all() for _ in range(3)]                     # a new 3-step episode
    assert flags == [False, False, True]
    assert set(info) >= {"reward_terms", "_reward_terms", "reached", "_reached", "outside", "_outside"}
    with pytest.raises(ValueError, match="one int seed"):
        venv.reset(seed=[1, 2, 3, 4, 5])


def test_vector_autoreset_only_the_worlds_that_ended():
    venv = LeaderNavVectorEnv(num_envs=3, config=SHORT)
    venv.reset(seed=0)
    driver = venv.driver
    driver.td["step_count"] = torch.tensor([[2], [0], [1]])              # world 0 ends on the next step
    zero = np.zeros((3, 2), np.float32)
    before = driver.td["pose"].clone()
    _, _, _, truncated, _ = venv.step(zero)
    assert truncated.tolist() == [True, False, False]
    _, reward, _, truncated, _ = venv.step(zero)
    assert reward[0] == 0 and reward[1] != 0 and truncated.tolist() == [False, False, True]
    assert not torch.equal(driver.td["pose"][0], before[0])                 # world 0 was redrawn
    torch.testing.assert_close(driver.td["pose"][1:], before[1:])             # at rest: the others did not move
    assert driver.td["step_count"].view(-1).tolist() == [0, 2, 3]


def test_formation_kwargs_build_the_config():
    cfg = formation_config(formation="square", controller="pd+rl", disturbance="disturbed")
    assert cfg.formation.name == "square" and cfg.disturbance == DISTURBANCE_PRESETS["disturbed"]
    assert (cfg.control.use_ff, cfg.control.use_pd, cfg.control.use_rl) == (False, True, True)
    rl = formation_config(controller="rl")
    assert not rl.control.use_ff and not rl.control.use_pd and rl.control.a_scaling == rl.follower.max_speed
    assert formation_config({"control": {"kp": 2.0}}).control.kp == 2.0
    with pytest.raises(ValueError, match="unknown controller"):
        formation_config(controller="ff+pd")
    with pytest.raises(ConfigError):
        formation_config(formation="hexagon")
    with pytest.raises(ValueError, match="use_rl"):
        formation_config({"control": {"use_rl": False}})
    env = gym.make(FORMATION_ID, formation="square", leader="pursuit")
    assert env.observation_space.shape == (4, 24) and env.action_space.shape == (4, 2)


def test_formation_episode_equals_torchrl_env():
    env = gym.make(FORMATION_ID)
    obs, _ = env.reset(seed=5)
    ref = make_formation_env(num_envs=1, seed=5)
    td = ref.reset()
    np.testing.assert_array_equal(obs, td["followers", "observation"][0].numpy())
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        td["followers", "action"] = torch.from_numpy(a)[None]
        out = ref.step(td)["next"]
        np.testing.assert_allclose(obs, out["followers", "observation"][0].numpy(), atol=1e-6)
        per = out["followers", "reward"][0, :, 0].numpy()
        np.testing.assert_allclose(info["follower_rewards"], per, atol=1e-5)
        assert reward == pytest.approx(per.sum(), abs=1e-4)
        td = out


def test_formation_vector_env():
    venv = gym.make_vec(FORMATION_ID, num_envs=2, config=SHORT, leader="pursuit")
    assert isinstance(venv, FormationVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 3, 20)
    zero = np.zeros((2, 3, 2), np.float32)
    rewards = [venv.step(zero)[1] for _ in range(4)]
    assert (rewards[3] == 0).all() and (rewards[0] != 0).all()          # step 4 is the autoreset step
    info = venv.step(zero)[4]
    assert info["follower_rewards"].shape == (2, 3) and info["_follower_rewards"].all()


def test_formation_render():
    env = gym.make(FORMATION_ID, render_mode="rgb_array", leader="pursuit")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3)
    env.step(np.zeros((3, 2), np.float32))
    assert not np.array_equal(env.render(), frame)
