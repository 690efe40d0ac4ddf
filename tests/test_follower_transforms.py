import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import FormationEnvConfig
from hhypidrl.envs import FormationEnv, make_formation_env
from hhypidrl.metrics import formation_mean_errors
from hhypidrl.transforms import ErrorHistory, FollowerObservationNorm, FormationErrorFeature, follower_obs_scale

F = "followers"


def _td(e, hist=None):
    td = TensorDict({F: TensorDict(position_error=torch.tensor(e).view(1, -1, 1), batch_size=[1, len(e)])},
                    batch_size=[1])
    if hist is not None:
        td[F, "error_history"] = torch.tensor(hist).view(1, len(e), 2)
    return td


def test_error_history_on_a_hand_built_sequence():
    t = ErrorHistory()
    seq = [[1.0, 2.0], [0.5, 1.5], [0.2, 1.0], [0.1, 0.4]]
    cur = t._reset(TensorDict(batch_size=[1]), _td(seq[0]))
    torch.testing.assert_close(cur[F, "error_history"][0], torch.tensor([[1.0, 1.0], [2.0, 2.0]]))
    for k in range(1, len(seq)):
        nxt = t._step(cur, _td(seq[k]))
        nxt[F, "position_error"] = torch.tensor(seq[k]).view(1, -1, 1)
        cur = nxt
    # at t=3: [|e_1|, |e_2|]
    torch.testing.assert_close(cur[F, "error_history"][0], torch.tensor([[0.5, 0.2], [1.5, 1.0]]))


def test_formation_error_feature_is_the_metric():
    td = TensorDict({F: TensorDict(position_error=torch.tensor([[[0.1], [0.2], [0.6]]]),
                                   spacing_error=torch.tensor([[[0.0], [0.3], [0.3]]]), batch_size=[1, 3])},
                    batch_size=[1])
    out = FormationErrorFeature()._call(td)[F, "formation_error"]
    torch.testing.assert_close(out, torch.tensor([[[0.3, 0.2]] * 3]))
    m_pos, m_sp = formation_mean_errors(td[F, "position_error"][..., 0], td[F, "spacing_error"][..., 0])
    torch.testing.assert_close(out[:, 0], torch.stack((m_pos, m_sp), -1))


def test_observation_norm_layout_for_three_followers():
    cfg = FormationEnvConfig()
    scale = follower_obs_scale(cfg, 3)
    assert scale.numel() == 20
    torch.testing.assert_close(scale[:8], torch.tensor([2.0, 2.0, 5.4, 5.4, 5.4, 3.4641016, 2.0, 2.0]))
    feats = {"error": torch.tensor([[[2.0, -4.0]]]), "rel_velocity": torch.tensor([[[5.4, 0.0]]]),
             "leader_state": torch.tensor([[[2.7, 3.4641016, 1.0, -2.0]]]), "peers": torch.tensor([[[2.0, 0, 0, 5.4] * 2]]),
             "error_history": torch.tensor([[[1.0, 2.0]]]), "formation_error": torch.tensor([[[4.0, 0.5]]])}
    td = TensorDict({F: TensorDict(feats, batch_size=[1, 1])}, batch_size=[1])
    obs = FollowerObservationNorm(cfg, 3)._call(td)[F, "observation"][0, 0]
    expect = torch.tensor([1.0, -2.0, 1.0, 0.0, 0.5, 1.0, 0.5, -1.0, 1, 0, 0, 1, 1, 0, 0, 1, 0.5, 1.0, 2.0, 0.25])
    torch.testing.assert_close(obs, expect)


def test_history_resets_only_the_reset_worlds():
    env = TransformedEnv(FormationEnv(batch_size=[2], leader_policy=PursuitLeader()), Compose(ErrorHistory()))
    td = env.reset()
    for _ in range(3):
        td["followers", "action"] = torch.zeros(2, 3, 2)
        td = step_mdp(env.step(td))
    before = td["followers", "error_history"].clone()
    assert not torch.allclose(before[..., 0], before[..., 1])
    td["_reset"] = torch.tensor([[True], [False]])
    out = env.reset(td)
    h = out["followers", "error_history"]
    e0 = out["followers", "position_error"][0]
    torch.testing.assert_close(h[0], e0.expand(3, 2))
    torch.testing.assert_close(h[1], before[1])


def test_full_stack_observation_matches_raw_values():
    env = make_formation_env(num_envs=3, leader_policy=PursuitLeader())
    ro = env.rollout(4, break_when_any_done=False)
    obs = ro["next", F, "observation"][:, -1]  # state t+1 = 4
    torch.testing.assert_close(obs[..., :2], ro["next", F, "error"][:, -1] / 2.0)
    torch.testing.assert_close(obs[..., 16], ro[F, "position_error"][:, -2, :, 0] / 2.0)  # |e_{t-1}| = |e_2|
    torch.testing.assert_close(obs[..., 17], ro[F, "position_error"][:, -1, :, 0] / 2.0)  # |e_t| = |e_3|
    mean_e = ro["next", F, "position_error"][:, -1, :, 0].mean(-1, keepdim=True).expand(3, 3)
    torch.testing.assert_close(obs[..., 18], mean_e / 2.0)
