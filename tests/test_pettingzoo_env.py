"""The PettingZoo front door: PettingZoo's own API and seed tests, and agreement with the Gymnasium env."""
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import hhypidrl.pettingzoo as hpz
from hhypidrl.gym.formation import FormationGymEnv

SHORT = {"world": {"max_steps": 20}}


def test_parallel_api_test_passes():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(hpz.parallel_env(config=SHORT), num_cycles=100)
    # the only warning: the API test's own probe reset(options={"options": 1}), which must be accepted
    assert [str(w.message) for w in caught] == [
        "FormationParallelEnv.reset(options=...) takes no options; ignored ['options']"]


def test_seed_test_and_aec_api_test_pass():
    parallel_seed_test(lambda: hpz.parallel_env(config=SHORT, leader="pursuit"), num_cycles=30)
    api_test(hpz.env(config=SHORT, leader="pursuit"), num_cycles=30)


def test_agents_spaces_and_per_agent_rewards():
    par = hpz.parallel_env(formation="square", config=SHORT)
    gym_env = FormationGymEnv(formation="square", config=SHORT)
    assert par.possible_agents == [f"follower_{i}" for i in range(4)]
    assert par.observation_space("follower_2").shape == (24,) and par.action_space("follower_0").shape == (2,)
    obs, infos = par.reset(seed=3)
    ref, _ = gym_env.reset(seed=3)
    np.testing.assert_array_equal(np.stack([obs[a] for a in par.agents]), ref)
    np.testing.assert_array_equal(par.state(), ref)
    rng = np.random.default_rng(0)
    for t in range(20):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in par.agents}
        agents = list(par.agents)
        obs, rewards, terms, truncs, infos = par.step(actions)
        ref, _, term, trunc, info = gym_env.step(np.stack([actions[a] for a in agents]))
        np.testing.assert_allclose([rewards[a] for a in agents], info["follower_rewards"], rtol=1e-6)
        assert all(terms[a] == term and truncs[a] == trunc for a in agents)
        assert infos["follower_1"]["position_error"] == pytest.approx(float(info["position_error"][1]))
        if term or trunc:
            break
    assert t == 19 and truncs["follower_0"] and par.agents == []              # the 20-step limit ends everyone
    with pytest.raises(RuntimeError, match="reset"):
        par.step(actions)
    par.reset(seed=0)
    with pytest.raises(ValueError, match="follower_3"):
        par.step({a: np.zeros(2, np.float32) for a in par.agents[:3]})


def test_check_interop_recipe_passes(capsys):
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "recipes" / "check_interop.py"
    spec = importlib.util.spec_from_file_location("check_interop", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--cycles", "50"])
    out = capsys.readouterr().out
    assert out.count(": passed") == 5 and "FAILED" not in out
