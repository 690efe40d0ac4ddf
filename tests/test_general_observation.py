"""The formation-general follower observation (issue 21): shapes for any N, known geometry, peer-order invariance."""
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.observations import GENERAL_FOLLOWER_OBS_NAMES, general_follower_observation
from hhypidrl.transforms import GeneralFollowerObservation

F = "followers"
R, V, W = 2.0, 5.4, 2.5          # r_norm, v_f,max, omega_norm of the hand-built cases


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_specs_hold_for_every_n(n):
    cfg = FormationEnvConfig(formation=FormationConfig(offsets=tuple((-2.0 * (k + 1), 0.5 * (-1) ** k)
                                                                     for k in range(n))))
    env = make_formation_env(cfg, num_envs=4, seed=0, leader_policy=PursuitLeader(), observation="general")
    check_env_specs(env, seed=0)
    obs = env.reset()[F, "observation"]
    assert obs.shape == (4, n, len(GENERAL_FOLLOWER_OBS_NAMES)) == (4, n, 11)
    # the slot part is the formation's own, scaled
    torch.testing.assert_close(obs[0, :, :2], torch.tensor(cfg.formation.offsets) / cfg.formation.r_norm)


def test_known_geometry_by_hand():
    """Three followers, a steady turn (v = 2, omega = 0.5): follower 0 rides its slot exactly (zero error, velocity
    equal to its slot's relative velocity omega (-r_y, r_x)); followers 1 and 2 are off by hand-chosen errors."""
    r = torch.tensor([[-2.0, 0.0], [-3.0, 1.7], [-3.0, -1.7]])
    e = torch.tensor([[[0.0, 0.0], [0.4, -0.2], [-0.1, 0.3]]])
    slot_rel = 0.5 * torch.stack((-r[:, 1], r[:, 0]), -1)
    u = (slot_rel + torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, -2.0]])).unsqueeze(0)
    lead = torch.tensor([2.0, 0.5, 0.0, 1.0]).expand(1, 3, 4)
    obs = general_follower_observation(e, u, lead, r, R, V, W)[0]
    torch.testing.assert_close(obs[:, 0:2], r / R)
    torch.testing.assert_close(obs[:, 2:4], e[0] / R)
    torch.testing.assert_close(obs[:, 4:6], torch.tensor([[0.0, 0.0], [1.0 / V, 0.0], [0.0, -2.0 / V]]))
    torch.testing.assert_close(obs[:, 6:8], torch.tensor([2.0 / V, 0.5 / W]).expand(3, 2))
    # follower 0's peers: e_0 - e_1 = (-0.4, 0.2), e_0 - e_2 = (0.1, -0.3): mean (-0.15, -0.05), max |.| 0.4472
    torch.testing.assert_close(obs[0, 8:10], torch.tensor([-0.15, -0.05]) / R)
    assert float(obs[0, 10]) == pytest.approx(math.hypot(0.4, 0.2) / R, rel=1e-6)
    # follower 1: e_1 - e_0 = (0.4, -0.2), e_1 - e_2 = (0.5, -0.5)
    torch.testing.assert_close(obs[1, 8:10], torch.tensor([0.45, -0.35]) / R)
    assert float(obs[1, 10]) == pytest.approx(math.hypot(0.5, 0.5) / R, rel=1e-6)


def test_pooled_part_does_not_depend_on_the_peers_order():
    """Permuting the followers permutes their observations (equivariance): each follower's pooled peers are the same
    whatever order its peers come in; one follower alone has zero peers."""
    g = torch.Generator().manual_seed(0)
    n = 5
    e, u = torch.randn(7, n, 2, generator=g), torch.randn(7, n, 2, generator=g)
    lead = torch.randn(7, 1, 4, generator=g).expand(7, n, 4)
    r = torch.randn(n, 2, generator=g) - torch.tensor([4.0, 0.0])
    obs = general_follower_observation(e, u, lead, r, R, V, W)
    perm = torch.tensor([3, 0, 4, 1, 2])
    permuted = general_follower_observation(e[:, perm], u[:, perm], lead[:, perm], r[perm], R, V, W)
    torch.testing.assert_close(permuted, obs[:, perm])
    one = general_follower_observation(e[:, :1], u[:, :1], lead[:, :1], r[:1], R, V, W)
    assert one.shape == (7, 1, 11) and torch.equal(one[..., 8:], torch.zeros(7, 1, 3))


def test_transform_writes_what_the_pure_function_computes():
    cfg = FormationEnvConfig(formation=FormationConfig(name="square"))
    env = make_formation_env(cfg, num_envs=3, seed=1, leader_policy=PursuitLeader(), observation="general")
    td = env.rollout(5, break_when_any_done=False)
    last = td[:, -1]["next"]
    expect = general_follower_observation(last[F, "error"], last[F, "rel_velocity"], last[F, "leader_state"],
                                          env.base_env.offsets, cfg.formation.r_norm, cfg.follower.max_speed,
                                          cfg.omega_norm)
    torch.testing.assert_close(last[F, "observation"], expect)
    t = GeneralFollowerObservation(cfg, env.base_env.offsets)
    out = t._call(TensorDict({F: TensorDict({k: last[F, k] for k in ("error", "rel_velocity", "leader_state")},
                                            batch_size=[3, 4])}, batch_size=[3]))
    torch.testing.assert_close(out[F, "observation"], expect)


def test_unknown_observation_is_refused():
    with pytest.raises(ValueError, match="observation must be 'paper' or 'general'"):
        make_formation_env(observation="pooled")
