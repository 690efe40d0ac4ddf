import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from hhypidrl.config import LeaderEnvConfig, LeaderRewardConfig
from hhypidrl.envs import REWARD_TERMS, AckermannNavEnv, make_leader_env
from hhypidrl.transforms import LeaderObservationNorm


@pytest.mark.parametrize("B", [1, 5])
def test_check_env_specs(B):
    check_env_specs(AckermannNavEnv(batch_size=[B]))
    check_env_specs(make_leader_env(num_envs=B))


def test_defaults_and_bad_batch_size():
    env = AckermannNavEnv(batch_size=[3])
    assert env.batch_size == torch.Size([3]) and env.action_spec.shape == (3, 2)
    with pytest.raises(ValueError, match="batch_size"):
        AckermannNavEnv(batch_size=[2, 2])


def test_spawn_rule_and_raw_observation():
    env = AckermannNavEnv(batch_size=[500], seed=3)
    td = env.reset()
    start, target = td["pose"][:, :2], td["target"]
    assert ((start >= 2) & (start <= 18)).all() and ((target >= 2) & (target <= 18)).all()
    assert ((start - target).norm(dim=-1) >= 8).all()
    assert (td["speed"] == 0).all() and (td["steer"] == 0).all()
    obs = td["observation"][0]
    x, y, th = td["pose"][0].tolist()
    dx, dy = (td["target"][0] - td["pose"][0, :2]).tolist()
    psi = (math.atan2(dy, dx) - th + math.pi) % (2 * math.pi) - math.pi
    assert obs.tolist() == pytest.approx([x, y, th, 0.0, dx, dy, math.hypot(dx, dy), psi], abs=1e-5)


def _set_state(td, pose, target, speed=0.0):
    td["pose"] = torch.tensor([pose], dtype=torch.float32)
    td["target"] = torch.tensor([target], dtype=torch.float32)
    td["speed"] = torch.tensor([[speed]])
    return td


def test_reaching_terminates_with_bonus():
    env = AckermannNavEnv(batch_size=[1])
    td = _set_state(env.reset(), (10.0, 10.0, 0.0), (10.7, 10.0), speed=3.0)
    td["action"] = torch.zeros(1, 2)
    nxt = env.step(td)["next"]
    assert nxt["terminated"].item() and not nxt["truncated"].item() and nxt["done"].item()
    assert nxt["reached"].item()
    assert nxt["reward_terms", "reach"].item() == 1000.0
    total = sum(nxt["reward_terms", k] for k in REWARD_TERMS)
    assert torch.allclose(total, nxt["reward"])


def test_leaving_the_region_terminates():
    env = AckermannNavEnv(batch_size=[1])
    td = _set_state(env.reset(), (19.9, 10.0, 0.0), (5.0, 5.0), speed=3.0)
    td["action"] = torch.zeros(1, 2)
    nxt = env.step(td)["next"]
    assert nxt["terminated"].item() and not nxt["reached"].item()


def test_standing_still_truncates_at_300_steps():
    env = AckermannNavEnv(batch_size=[2])
    ro = env.rollout(400, lambda td: td.set("action", torch.tensor([[-1.0, 0.0]] * 2)), break_when_any_done=False,
                     auto_reset=True)
    done = ro["next", "done"].squeeze(-1)
    assert done[:, :299].sum() == 0 and done[:, 299].all()
    assert ro["next", "truncated"][:, 299].all() and not ro["next", "terminated"][:, 299].any()
    assert (ro["next", "reward_terms", "speed"][:, :299] == -50).all()   # standing still is penalised


def test_partial_reset_leaves_other_worlds_untouched():
    env = AckermannNavEnv(batch_size=[4], seed=1)
    td = env.reset()
    td["action"] = torch.ones(4, 2)
    td = env.step(td)["next"].clone()
    before = td.clone()
    td["_reset"] = torch.tensor([[True], [False], [True], [False]])
    out = env.reset(td)
    for k in ("pose", "speed", "steer", "target", "step_count"):
        assert torch.equal(out[k][[1, 3]], before[k][[1, 3]]), k
    assert (out["step_count"][[0, 2]] == 0).all() and (out["speed"][[0, 2]] == 0).all()
    assert not torch.equal(out["target"][[0, 2]], before["target"][[0, 2]])


def test_seeded_resets_are_reproducible():
    a = AckermannNavEnv(batch_size=[6])
    b = AckermannNavEnv(batch_size=[6])
    a.set_seed(42)
    b.set_seed(42)
    assert torch.equal(a.reset()["pose"], b.reset()["pose"])
    b.set_seed(43)
    assert not torch.equal(a.reset()["pose"], b.reset()["pose"])


def test_normalisation_transform_values_and_spec():
    env = make_leader_env(num_envs=2, seed=0)
    td = env.reset()
    raw = env.base_env.reset()["observation"]   # same seed consumed differently: recompute from state
    x, y, th = td["pose"].unbind(-1)
    d = td["target"] - td["pose"][:, :2]
    psi = torch.remainder(torch.atan2(d[:, 1], d[:, 0]) - th + math.pi, 2 * math.pi) - math.pi
    expected = torch.stack([x / 39, y / 39, th / math.pi, torch.zeros(2), d[:, 0] / 20, d[:, 1] / 20,
                            d.norm(dim=-1) / math.hypot(20, 20), psi / math.pi], -1)
    assert torch.allclose(td["observation"], expected, atol=1e-6)
    assert raw.shape == (2, 8)
    spec = env.observation_spec["observation"]
    assert spec.shape == (2, 8) and spec.is_in(td["observation"])
    t = LeaderObservationNorm(out_keys=["obs_norm"])
    out = t(TensorDict(observation=torch.ones(1, 8) * 39, batch_size=[1]))
    assert out["observation"][0, 0] == 39 and out["obs_norm"][0, 0] == pytest.approx(1.0)
    assert out["obs_norm"][0, 3] == pytest.approx(13.0)


def test_potential_reward_mode_in_env():
    env = AckermannNavEnv(LeaderEnvConfig(reward=LeaderRewardConfig(mode="potential")), batch_size=[3])
    ro = env.rollout(20, break_when_any_done=False)
    assert (ro["next", "reward_terms", "dist"].abs() < 1.0).all()   # shaped terms are small differences
