import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import ControlConfig, FollowerRewardConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import FOLLOWER_REWARD_TERMS, FormationEnv, make_formation_env
from hhypidrl.rewards import (follower_holding_reward, follower_pos_reward, follower_progress_reward,
                              follower_proximity_penalty, follower_reward_terms, follower_spacing_reward,
                              follower_terminal_reward)

RC = FollowerRewardConfig()


def _cfg(n, **control):
    offsets = tuple((-2.0 * (k + 1), 0.0) for k in range(n))
    return FormationEnvConfig(formation=FormationConfig(offsets=offsets), control=ControlConfig(**control))


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("b", [1, 8])
def test_check_env_specs(n, b):
    env = make_formation_env(_cfg(n), num_envs=b, leader_policy=PursuitLeader())
    check_env_specs(env)
    td = env.reset()
    assert td["followers", "observation"].shape == (b, n, 12 + 4 * (n - 1))
    assert env.full_action_spec["followers", "action"].shape == (b, n, 2)
    base = env.base_env
    assert set(base.reward_keys) == {("followers", "reward")}
    assert {"done", ("followers", "done")} <= set(base.done_keys)


def test_reward_terms_hand_computed():
    e = torch.tensor([[0.0, 0.2, 1.0]])
    torch.testing.assert_close(follower_pos_reward(e, RC), 8 * torch.exp(-2 * e))
    torch.testing.assert_close(follower_spacing_reward(torch.tensor([[0.5]]), RC), torch.tensor([[4 * math.exp(-1.5)]]))
    torch.testing.assert_close(follower_holding_reward(e, RC), torch.tensor([[6.0, 6 * math.exp(-0.4), 0.0]]))
    torch.testing.assert_close(follower_progress_reward(torch.tensor([[0.3, 0.5]]), torch.tensor([[0.5, 0.3]]), RC),
                               torch.tensor([[0.6, 0.0]]))
    # follower 0: 0.9 m from the leader, 1.125 m from follower 1; follower 1 far from the leader
    d_leader = torch.tensor([[0.9, 3.0]])
    d_peers = torch.tensor([[[0.0, 1.125], [1.125, 0.0]]])
    pen = follower_proximity_penalty(d_leader, d_peers, RC)
    torch.testing.assert_close(pen, torch.tensor([[-6 * 0.25 - 6 * 0.25, -6 * 0.25]]))
    term = follower_terminal_reward(torch.tensor([[0.2, 0.7], [0.2, 0.7]]), torch.tensor([False, True]),
                                    torch.tensor([True, True]), RC)
    torch.testing.assert_close(term, torch.tensor([[50.0, 0.0], [-100.0, -100.0]]))
    terms = follower_reward_terms(e=e[:, :2], e_prev=e[:, :2], e_dist=torch.zeros(1, 2), d_leader=d_leader,
                                  d_peers=d_peers, collided=torch.tensor([False]), reached=torch.tensor([False]), cfg=RC)
    assert tuple(terms) == FOLLOWER_REWARD_TERMS


class _Still(PursuitLeader):
    def __init__(self):
        super().__init__(cruise_speed=0.0)


def test_collision_ends_episode_with_penalty():
    env = FormationEnv(_cfg(3, use_ff=False, use_pd=False, use_rl=True), batch_size=[2], leader_policy=_Still())
    td = env.reset()
    p = td["followers", "position"].clone()
    p[0, 1] = p[0, 0] + torch.tensor([0.3, 0.0])  # world 0: followers 0 and 1 overlap
    td["followers", "position"] = p
    td["followers", "action"] = torch.zeros(2, 3, 2)
    out = env.step(td)["next"]
    assert out["collision"][:, 0].tolist() == [True, False]
    assert out["terminated"][:, 0].tolist() == [True, False]
    assert out["followers", "done"][0].all() and not out["followers", "done"][1].any()
    torch.testing.assert_close(out["followers", "reward_terms", "terminal"][0], torch.full((3, 1), -100.0))
    total = sum(out["followers", "reward_terms", k] for k in FOLLOWER_REWARD_TERMS)
    torch.testing.assert_close(out["followers", "reward"], total)


def test_p_only_error_halves_each_step_with_a_still_leader():
    env = FormationEnv(_cfg(3, use_ff=False, use_rl=False, kd=0.0), batch_size=[4], leader_policy=_Still())
    ro = env.rollout(5, break_when_any_done=False)
    e = torch.cat((ro["followers", "position_error"][:, :1], ro["next", "followers", "position_error"]), 1)
    torch.testing.assert_close(e[:, 1:], 0.5 * e[:, :-1], atol=1e-5, rtol=1e-4)  # e_{t+1} = (1 - K_p dt) e_t


def test_synchronous_stepping_ff_keeps_slot_on_a_straight_line():
    """Leader already at cruise, heading straight at its target: the FF read at t is exact for t+1."""
    env = FormationEnv(_cfg(3, use_pd=False, use_rl=False), batch_size=[1], leader_policy=PursuitLeader())
    td = env.reset()
    goal = td["leader_target"][0]
    start = goal - torch.tensor([10.0, 0.0])
    td["leader_pose"] = torch.tensor([[*start.tolist(), 0.0]])
    td["leader_speed"] = torch.tensor([[2.4]])
    td["leader_observation"][0] = torch.tensor([*start.tolist(), 0.0, 2.4, 10.0, 0.0, 10.0, 0.0])
    slots = start + torch.tensor([[-2.0, 0.0], [-4.0, 0.0], [-6.0, 0.0]])
    td["followers", "position"] = slots.unsqueeze(0)
    td["followers", "error"] = torch.zeros(1, 3, 2)
    td["followers", "action"] = torch.zeros(1, 3, 2)
    nxt = env.step(td)["next"]
    torch.testing.assert_close(nxt["followers", "position"][0], slots + torch.tensor([0.24, 0.0]), atol=1e-5, rtol=0)
    assert nxt["followers", "position_error"].abs().max() < 1e-5


def test_truncation_and_reset_rows():
    cfg = _cfg(1).replace(world=FormationEnvConfig().world.replace(max_steps=3))
    env = FormationEnv(cfg, batch_size=[3], leader_policy=PursuitLeader())
    ro = env.rollout(3, break_when_any_done=False)
    assert ro["next", "truncated"][:, -1].all() and not ro["next", "terminated"].any()
    assert ro["next", "followers", "truncated"][:, -1].all()


def test_default_leader_loads_lazily_or_fails_clearly():
    try:
        import hhypidrl.agents.leader  # noqa: F401
    except ImportError:
        pytest.skip("the shipped leader is not available yet")
    try:
        env = FormationEnv(batch_size=[2])
    except FileNotFoundError as exc:
        pytest.skip(f"the shipped leader checkpoint is missing: {exc}")
    td = env.rollout(3)
    assert td["leader_pose"].shape == (2, 3, 3)


def test_evaluate_recipe_and_figures(tmp_path):
    import json

    from _recipes import load_recipe
    from hhypidrl.plotting.formation import animate_formation, fig_formation_trajectory
    mod = load_recipe("evaluate_followers")
    out = mod.main(["--leader", "pursuit", "--episodes", "4", "--json", str(tmp_path / "s.json"), "--no-figures"])
    saved = json.loads((tmp_path / "s.json").read_text())
    assert {"avg_pos_err", "avg_dist_err", "success_rate", "episodes"} <= set(saved) and saved["episodes"] == 4
    assert out["avg_pos_err"] == saved["avg_pos_err"]
    with pytest.raises(SystemExit, match="followers"):
        mod.main(["--controller", "hm-drl", "--leader", "pursuit", "--followers", str(tmp_path / "none.pt")])
    from hhypidrl.agents.followers import shipped_followers_path
    if shipped_followers_path().exists():  # the shipped residual is applied: the result differs from FF + PD's
        args = ["--leader", "pursuit", "--episodes", "4", "--no-figures"]
        hm = mod.main(["--controller", "hm-drl", *args])
        assert hm["config"]["control"]["use_rl"] and hm["avg_pos_err"] != mod.main(args)["avg_pos_err"]
    traj = {"leader_pose": torch.zeros(3, 3), "positions": torch.ones(3, 2, 2), "desired": torch.ones(3, 2, 2),
            "target": torch.tensor([5.0, 5.0])}
    assert fig_formation_trajectory(traj, tmp_path / "t.png").exists()
    assert animate_formation(traj, tmp_path / "t.gif").exists()


def test_damping_residual_cancels_part_of_the_derivative_gain():
    """FF + PD + DampingResidual(c) (a_scaling 1, unsaturated) commands what FF + PD with K_d - c commands."""
    from tensordict import TensorDict
    from hhypidrl.control import hm_drl_command
    from hhypidrl.config import ControlConfig, FollowerConfig
    from hhypidrl.follower_eval import DampingResidual
    rate = torch.tensor([[[0.3, -0.2], [2.0, -5.0], [0.0, 0.1]]])
    td = DampingResidual(0.5)(TensorDict({"followers": TensorDict(error_rate=rate, batch_size=[1, 3])}, batch_size=[1]))
    action = td["followers", "action"]
    assert torch.allclose(action, torch.tensor([[[-0.15, 0.1], [-1.0, 1.0], [0.0, -0.05]]]))  # clipped to [-1, 1]
    small = rate[:, [0, 2]]
    kw = dict(error=torch.full_like(small, 0.05), error_rate=small, leader_theta=torch.zeros(1), leader_v=torch.ones(1),
              omega=torch.zeros(1), alpha=torch.zeros(1), offsets=torch.tensor([[-1.0, 1.0], [-1.0, -1.0]]), dt=0.1,
              follower=FollowerConfig())
    with_res = hm_drl_command(action=action[:, [0, 2]], control=ControlConfig(), **kw)["v_local"]
    lower_kd = hm_drl_command(action=torch.zeros_like(small), control=ControlConfig(kd=1.0), **kw)["v_local"]
    assert torch.allclose(with_res, lower_kd, atol=1e-6)
    # with a proportional part k: the same command as K_p + k, K_d - c
    td = TensorDict({"followers": TensorDict(error=kw["error"], error_rate=small, batch_size=[1, 2])}, batch_size=[1])
    action = DampingResidual(0.5, k=2.0)(td)["followers", "action"]
    assert torch.allclose(action, 2.0 * kw["error"] - 0.5 * small)
    with_res = hm_drl_command(action=action, control=ControlConfig(), **kw)["v_local"]
    retuned = hm_drl_command(action=torch.zeros_like(small), control=ControlConfig(kp=7.0, kd=1.0), **kw)["v_local"]
    assert torch.allclose(with_res, retuned, atol=1e-6)
