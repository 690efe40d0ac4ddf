"""The front doors refuse what they cannot use (issue 22 item 3): actions of another shape or with NaN/inf,
a step after the episode ended, a bad ``num_envs``, seed, ``reset(options)`` or PettingZoo agent name; each is
one ``ValueError`` (``ResetNeeded`` for the order) naming what was wrong, and a refused call changes nothing."""
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

import hhypidrl  # noqa: F401  (registers the ids)
import hhypidrl.pettingzoo as hpz
from hhypidrl.gym import FORMATION_ID, LEADER_NAV_ID
from hhypidrl.gym._driver import ResetNeeded
from hhypidrl.gym.formation import FormationGymEnv, FormationVectorEnv
from hhypidrl.gym.leader import LeaderNavEnv, LeaderNavVectorEnv

SHORT = {"world": {"max_steps": 3}}


def _leader():
    return LeaderNavEnv(config=SHORT)


def _leader_vec():
    return LeaderNavVectorEnv(num_envs=4, config=SHORT)


def _formation():
    return FormationGymEnv(config=SHORT, leader="pursuit")


def _formation_vec():
    return FormationVectorEnv(num_envs=2, config=SHORT, leader="pursuit")


DOORS = {"LeaderNav": _leader, "LeaderNav-vec": _leader_vec, "Formation": _formation, "Formation-vec": _formation_vec}


@pytest.fixture(scope="module")
def doors():
    return {name: make() for name, make in DOORS.items()}


def _shape(env):
    return env.action_space.shape


# ------------------------------------------------------------------ actions
@pytest.mark.parametrize("name", DOORS)
def test_wrong_shape_is_refused_naming_the_shape(doors, name):
    env = doors[name]
    env.reset(seed=0)
    shape = _shape(env)
    for bad in (np.zeros(int(np.prod(shape)) + (len(shape) == 1), np.float32),   # flattened (or one value more)
                np.zeros((1, *shape), np.float32),                      # an extra batch dimension
                np.zeros(shape[:-1] + (3,), np.float32),                # another size
                np.zeros((), np.float32)):                              # a scalar
        with pytest.raises(ValueError, match=rf"must have shape {re.escape(str(shape))}, got {re.escape(str(bad.shape))}"):
            env.step(bad)
    if len(shape) > 1:                                                  # a transposed batch mixes worlds up
        swapped = (shape[1], shape[0], *shape[2:])
        with pytest.raises(ValueError, match=rf"got {re.escape(str(swapped))} \(transposed\? the axes are in another order\)"):
            env.step(np.zeros(swapped, np.float32))


@pytest.mark.parametrize("name", DOORS)
@pytest.mark.parametrize("value, word", [(np.nan, "nan"), (np.inf, "inf"), (-np.inf, "-inf")])
def test_non_finite_action_is_refused_naming_the_entry(doors, name, value, word):
    env = doors[name]
    env.reset(seed=0)
    shape = _shape(env)
    action = np.zeros(shape, np.float32)
    idx = tuple(s - 1 for s in shape)
    action[idx] = value
    what = "actions" if "vec" in name else "action"
    with pytest.raises(ValueError, match=rf"{what} must be finite: {what}\[{', '.join(map(str, idx))}\] = {word}$"):
        env.step(action)


@pytest.mark.parametrize("bad, needle", [(["a", "b"], "must be numbers"), ([True, False], "must be numbers"),
                                         ([[0.0], [0.0, 1.0]], "must be an array of numbers"),
                                         (None, "must be numbers")])
def test_non_numeric_action_is_refused(doors, bad, needle):
    env = doors["LeaderNav"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=needle):
        env.step(bad)


def test_many_bad_entries_are_counted(doors):
    env = doors["LeaderNav-vec"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\[0, 0\] = nan, .* and 4 more$"):
        env.step(np.full((4, 2), np.nan))


def test_a_refused_step_changes_nothing():
    """After refused actions the env goes on exactly as one that never saw them."""
    env, ref = LeaderNavEnv(), LeaderNavEnv()
    env.reset(seed=5)
    ref.reset(seed=5)
    for bad in (np.array([np.nan, 0.0]), np.zeros((1, 2)), np.zeros(3)):
        with pytest.raises(ValueError):
            env.step(bad)
    a = np.array([0.5, -0.2], np.float32)
    out, want = env.step(a), ref.step(a)
    np.testing.assert_array_equal(out[0], want[0])
    assert out[1] == want[1]


def test_valid_actions_in_other_forms_are_accepted():
    """float64, ints, lists and CPU torch tensors are fine; huge finite values are clipped to the space
    (the env clips there too) rather than overflowing float32."""
    env, ref = LeaderNavEnv(), LeaderNavEnv()
    env.reset(seed=1)
    ref.reset(seed=1)
    for action, same in (([1, 0], [1.0, 0.0]), (np.array([1e300, -1e300]), [1.0, -1.0]),
                         (torch.tensor([0.25, 0.5], requires_grad=True), [0.25, 0.5])):
        out, want = env.step(action), ref.step(np.array(same, np.float32))
        np.testing.assert_array_equal(out[0], want[0])


# ------------------------------------------------------------------ order: reset before step, again after the end
@pytest.mark.parametrize("make", [_leader, _formation], ids=["LeaderNav", "Formation"])
def test_single_env_refuses_a_step_after_the_episode_ended(make):
    env = make()
    zero = np.zeros(env.action_space.shape, np.float32)
    with pytest.raises(ResetNeeded, match=r"reset\(\) before step"):
        env.step(zero)
    env.reset(seed=0)
    for _ in range(3):
        *_, terminated, truncated, _ = env.step(zero)
    assert truncated
    with pytest.raises(ResetNeeded, match=r"the episode ended \(truncated\); call reset\(\) before step\(\)"):
        env.step(zero)
    # Gymnasium's own error class and a RuntimeError both catch it
    with pytest.raises(gym.error.ResetNeeded):
        env.step(zero)
    with pytest.raises(RuntimeError):
        env.step(zero)
    env.reset(seed=0)
    assert env.step(zero)[3] is False


def test_single_env_refuses_a_step_after_termination():
    env = LeaderNavEnv()
    env.reset(seed=0)
    env.driver.td["pose"] = torch.tensor([[19.5, 10.0, 0.0]])       # heading +x, 0.5 m from the border
    env.driver.td["target"] = torch.tensor([[5.0, 10.0]])
    for _ in range(20):
        *_, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["outside"]
    with pytest.raises(ResetNeeded, match=r"the episode ended \(terminated\)"):
        env.step(np.zeros(2, np.float32))


def test_vector_envs_keep_autoresetting():
    venv = _leader_vec()
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((4, 2), np.float32))                        # past the 3-step limit: no error


# ------------------------------------------------------------------ num_envs, seeds, options
@pytest.mark.parametrize("cls", [LeaderNavVectorEnv, FormationVectorEnv])
@pytest.mark.parametrize("bad", [2.7, 2.0, True, 0, -1, "4", None])
def test_num_envs_must_be_an_int_at_least_one(cls, bad):
    with pytest.raises(ValueError, match=rf"{cls.__name__}: num_envs must be an int >= 1, got {bad!r}"):
        cls(num_envs=bad, config=SHORT, **({"leader": "pursuit"} if cls is FormationVectorEnv else {}))


def test_num_envs_through_make_vec():
    with pytest.raises(ValueError, match="num_envs must be an int >= 1, got 2.7"):
        gym.make_vec(LEADER_NAV_ID, num_envs=2.7)
    assert gym.make_vec(LEADER_NAV_ID, num_envs=np.int64(3)).num_envs == 3


@pytest.mark.parametrize("name", DOORS)
@pytest.mark.parametrize("bad", [-1, 2 ** 32, 2.5, True, "1", np.float64(3.0)])
def test_bad_seeds_are_refused(doors, name, bad):
    with pytest.raises(ValueError, match=rf"seed must be None or an int in \[0, 4294967295\], got"):
        doors[name].reset(seed=bad)


@pytest.mark.parametrize("name", DOORS)
def test_good_seeds_are_accepted(doors, name):
    env = doors[name]
    a, _ = env.reset(seed=2 ** 32 - 1)
    b, _ = env.reset(seed=np.int64(2 ** 32 - 1))
    np.testing.assert_array_equal(a, b)
    env.reset(seed=0)
    env.reset(seed=None)


@pytest.mark.parametrize("name", DOORS)
def test_unknown_reset_options_are_refused(doors, name):
    env = doors[name]
    owner = type(env).__name__
    with pytest.raises(ValueError, match=rf"{owner}.reset\(options=...\): unknown option\(s\) \['foo'\]; it takes none"):
        env.reset(seed=0, options={"foo": 1})
    with pytest.raises(ValueError, match=r"must be a dict or None, got list"):
        env.reset(options=["foo"])
    env.reset(seed=0, options={})
    env.reset(seed=0, options=None)


def test_vector_reset_mask_is_refused():
    """Gymnasium's reset_mask (same-step autoreset) is not silently ignored: these envs reset on the next step."""
    venv = _leader_vec()
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['reset_mask'\]"):
        venv.reset(options={"reset_mask": np.ones(4, bool)})


def test_make_forwards_the_checks():
    env = gym.make(LEADER_NAV_ID)
    with pytest.raises(ValueError, match="seed must be"):
        env.reset(seed=-3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(2,\), got \(1, 2\)"):
        env.step(np.zeros((1, 2), np.float32))
    fenv = gym.make(FORMATION_ID, leader="pursuit")
    fenv.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be finite: action\[2, 1\] = nan"):
        fenv.step(np.array([[0, 0], [0, 0], [0, np.nan]]))


# ------------------------------------------------------------------ PettingZoo
@pytest.fixture(scope="module")
def par():
    return hpz.parallel_env(config=SHORT, leader="pursuit")


def _zeros(par):
    return {a: np.zeros(2, np.float32) for a in par.agents}


def test_pettingzoo_unknown_agent_is_refused_naming_the_agents(par):
    par.reset(seed=0)
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['follower_9'\]; the agents are "
                                         r"\['follower_0', 'follower_1', 'follower_2'\]"):
        par.step({**_zeros(par), "follower_9": np.zeros(2)})
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['leader'\]"):
        par.step({"leader": np.zeros(2)})


def test_pettingzoo_missing_agent_is_refused(par):
    par.reset(seed=0)
    actions = _zeros(par)
    del actions["follower_1"]
    with pytest.raises(ValueError, match=r"actions missing for \['follower_1'\]"):
        par.step(actions)


def test_pettingzoo_per_agent_shape_and_finiteness(par):
    par.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\['follower_2'\] must have shape \(2,\), got \(1, 2\)"):
        par.step({**_zeros(par), "follower_2": np.zeros((1, 2))})
    with pytest.raises(ValueError, match=r"actions\['follower_0'\] must be finite: actions\['follower_0'\]\[1\] = inf"):
        par.step({**_zeros(par), "follower_0": np.array([0.0, np.inf])})
    with pytest.raises(ValueError, match=r"actions must be a dict"):
        par.step([np.zeros(2)] * 3)
    obs, rewards, *_ = par.step(_zeros(par))                            # nothing was stepped by the refusals
    assert all(np.isfinite(r) for r in rewards.values())


def test_pettingzoo_seed_and_options(par):
    with pytest.raises(ValueError, match="seed must be None or an int"):
        par.reset(seed=-1)
    with pytest.raises(ValueError, match="must be a dict or None"):
        par.reset(options="fast")
    # PettingZoo's own API tests pass reset(options={"options": 1}) and need it accepted: a warning, not silence
    with pytest.warns(UserWarning, match=r"takes no options; ignored \['foo'\]"):
        par.reset(seed=0, options={"foo": 1})
