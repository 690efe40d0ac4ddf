"""The memory pre-flight (issue 22): its estimates bound what is measured, and a run that would not fit is refused in
one line naming the fields, before the run folder is touched."""
import pytest
import torch

from hhypidrl import preflight
from hhypidrl.agents.sac import make_actor, make_critic, make_sac_agent
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import ConfigError, ControlConfig, FormationEnvConfig, LeaderSACConfig, disturbance_preset
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs import AckermannNavEnv, make_formation_env
from hhypidrl.training.followers import FollowerTrainer
from hhypidrl.training.leader import LeaderTrainer

GiB = 2 ** 30


def _numel(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_mlp_sizes_are_the_networks_parameter_counts():
    assert preflight.mlp_floats(20, 64, 4) == _numel(make_actor(20, 2, 64))
    assert preflight.mlp_floats(22, 64, 1) == _numel(make_critic(20, 2, 64))
    agent = make_sac_agent(20, 2, hidden=64)
    trained = _numel(agent.actor) + sum(p.numel() for p in agent.loss.qvalue_network_params.values(True, True))
    assert preflight.sac_floats(20, 2, 64) >= 3 * trained                  # weights + Adam's two moments


@pytest.mark.parametrize("n_followers, config", [
    (3, FormationEnvConfig()),
    (3, FormationEnvConfig(disturbance=disturbance_preset("disturbed"), control=ControlConfig(
        ff_source="intent", leader_estimator="kalman", leader_plan=True, disturbance_observer=True))),
])
def test_rollout_bytes_per_step_bound_what_a_rollout_holds(n_followers, config):
    ro = make_formation_env(config, num_envs=8, leader_policy=PursuitLeader()).rollout(4, break_when_any_done=False)
    measured = ro.bytes() / 32
    assert measured <= preflight.formation_step_bytes(n_followers) <= 3 * measured
    ro = AckermannNavEnv(batch_size=[8]).rollout(4, break_when_any_done=False)
    measured = ro.bytes() / 32
    assert measured <= preflight.LEADER_STEP_BYTES <= 3 * measured


def test_check_memory_names_the_largest_parts(monkeypatch):
    monkeypatch.setattr(preflight, "available_bytes", lambda device: 10 * GiB)
    preflight.check_memory({"a (x)": 7 * GiB, "b (y)": GiB // 100}, "cpu")           # fits in 80 %
    with pytest.raises(ConfigError) as err:
        preflight.check_memory({"networks (hidden)": 9 * GiB, "tiny (z)": 1}, "cpu")
    assert "networks (hidden): 9.0 GiB" in str(err.value) and "tiny" not in str(err.value)
    monkeypatch.setattr(preflight, "available_bytes", lambda device: None)
    preflight.check_memory({"a": 10 ** 15}, "cpu")                                    # unknown: not checked


def test_trainers_refuse_before_the_run_folder_exists(monkeypatch, tmp_path):
    monkeypatch.setattr(preflight, "available_bytes", lambda device: GiB)
    with pytest.raises(ConfigError, match=r"replay buffer \(buffer_size\)"):
        LeaderTrainer(tmp_path / "l", LeaderSACConfig(buffer_size=10 ** 8), progress=False)
    with pytest.raises(ConfigError, match=r"networks \(hidden, one set per follower\)"):
        FollowerTrainer(tmp_path / "f", FollowerSACConfig(hidden=8192), progress=False, leader_policy=PursuitLeader())
    assert not (tmp_path / "l").exists() and not (tmp_path / "f").exists()
    monkeypatch.setattr(preflight, "available_bytes", lambda device: 64 * GiB)
    trainer = FollowerTrainer(tmp_path / "ok", FollowerSACConfig(), progress=False, leader_policy=PursuitLeader())
    trainer.lock.release()                                                           # the default run fits
