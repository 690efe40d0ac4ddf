"""Regression tests for the performance rewrite of the env hot paths (issue 5).

Each fast path is pinned to the formula it replaced, and seeded rollouts are pinned to digests
recorded with the code before the rewrite (commit c7090a7).
"""
import pytest
import torch

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import FollowerConfig, LeaderEnvConfig
from hhypidrl.envs import FormationEnv, make_formation_env, make_leader_env
from hhypidrl.formations import collisions, collisions_from_distances, leader_distances, pairwise_distances
from hhypidrl.metrics import spacing_errors
from hhypidrl.rewards import leader_reward_terms


def test_collisions_from_distances_matches_eye_padding_formula():
    g = torch.Generator().manual_seed(0)
    p, lead, f = torch.rand(500, 3, 2, generator=g) * 2, torch.rand(500, 2, generator=g) * 2, FollowerConfig()
    d_ff = pairwise_distances(p) + torch.eye(3) * 1e9
    old = (d_ff < f.collide_follower).flatten(-2).any(-1) | ((p - lead[:, None]).norm(dim=-1) < f.collide_leader).any(-1)
    assert old.any() and not old.all()
    assert torch.equal(collisions(p, lead, f), old)
    assert torch.equal(collisions_from_distances(pairwise_distances(p), leader_distances(p, lead), f), old)


def test_spacing_errors_match_inline_formula():
    p, r = torch.randn(64, 3, 2), torch.randn(3, 2)
    d = (p.unsqueeze(-2) - p.unsqueeze(-3)).norm(dim=-1)
    d_star = (r.unsqueeze(-2) - r.unsqueeze(-3)).norm(dim=-1)
    assert torch.equal(spacing_errors(p, r), (d - d_star).abs().sum(-1) / 2)


def test_peer_features_match_advanced_indexing():
    env = FormationEnv(batch_size=[16], leader_policy=PursuitLeader())
    p, vel = torch.randn(16, 3, 2), torch.randn(16, 3, 2)
    zeros = torch.zeros(16)
    feats, _ = env._follower_features(p, vel, torch.randn(16, 3), zeros, zeros, zeros)
    idx = env.peer_index
    old = torch.cat((p[:, idx] - p.unsqueeze(-2), vel[:, idx] - vel.unsqueeze(-2)), -1).flatten(-2)
    assert torch.equal(feats["peers"], old)


def test_partial_reset_redraws_only_masked_rows():
    env = make_formation_env(num_envs=6, leader_policy=PursuitLeader())
    td = env.reset()
    before = td.clone()
    mask = torch.tensor([True, False, False, True, False, False]).unsqueeze(-1)
    td.set("_reset", mask)
    after = env.reset(td)
    keep = ~mask[:, 0]
    assert torch.equal(after["leader_pose"][keep], before["leader_pose"][keep])
    assert not torch.equal(after["leader_pose"][~keep], before["leader_pose"][~keep])
    assert (after["followers", "observation"][~keep].abs().sum(-1) > 0).all()


def test_leader_reward_terms_potential_mode_needs_previous_values():
    t = torch.zeros(2)
    cfg = LeaderEnvConfig().reward
    pot = type(cfg).from_dict({**cfg.to_dict(), "mode": "potential"})
    kw = dict(dist=t, psi=t, v=t, phi=t, phi_prev=t, reached=t.bool(), out_of_bounds=t.bool(), robot=LeaderEnvConfig().robot)
    leader_reward_terms(dist_prev=None, psi_prev=None, cfg=cfg, **kw)
    with pytest.raises(ValueError, match="potential"):
        leader_reward_terms(dist_prev=None, psi_prev=None, cfg=pot, **kw)


def _digest_rollout(env, key, shape):
    g = torch.Generator().manual_seed(1)

    def policy(td):
        return td.set(key, torch.rand(*shape, generator=g) * 2 - 1)

    with torch.no_grad():
        return env.rollout(120, policy, break_when_any_done=False)


def _sums(ro, keys):
    return [float(ro[k].double().sum()) for k in keys]


@pytest.mark.parametrize("mode, reward_sum", [("paper", -6316.5117), ("potential", -12166.4054)])
def test_leader_seeded_rollout_matches_pre_rewrite_digest(mode, reward_sum):
    d = LeaderEnvConfig().to_dict()
    cfg = LeaderEnvConfig.from_dict({**d, "reward": {**d["reward"], "mode": mode}})
    ro = _digest_rollout(make_leader_env(cfg, num_envs=8, seed=3), "action", (8, 2))
    got = _sums(ro, [("next", "reward"), ("next", "observation"), ("next", "pose")])
    assert got == pytest.approx([reward_sum, 957.127, 16795.9307], abs=2e-3)
    assert int(ro["next", "done"].sum()) == 4


def test_formation_seeded_rollout_matches_pre_rewrite_digest():
    env = make_formation_env(num_envs=8, seed=3, leader_policy=PursuitLeader())
    ro = _digest_rollout(env, ("followers", "action"), (8, 3, 2))
    got = _sums(ro, [("next", "followers", "reward"), ("next", "followers", "observation"),
                     ("next", "followers", "position"), ("next", "leader_pose"), ("followers", "observation")])
    assert got == pytest.approx([36773.5442, 3298.7335, 50487.6514, 18034.6387, 3331.5459], abs=2e-3)
    assert int(ro["next", "done"].sum()) == 12


def _partial_reset_inputs(env, rows, batch):
    """A post-``step_mdp`` tensordict with a partial ``_reset`` at ``rows``, and the env's reset output."""
    with torch.no_grad():
        nxt = env._step_mdp(env.step(env.rand_action(env.reset())))
    mask = torch.zeros(batch, dtype=torch.bool)
    mask[rows] = True
    for key in env.reset_keys:
        done_key = "done" if key == "_reset" else (*key[:-1], "done")
        shape = nxt.get(done_key).shape
        nxt.set(key, mask.view(batch, *[1] * (len(shape) - 1)).expand(shape).clone())
    nxt.set("only_in_input", torch.randn(batch, 5))
    with torch.no_grad():
        reset = env._reset(nxt.select(*env.reset_keys).clone())
    reset.set("only_in_reset", torch.ones(batch, 2))
    return nxt, reset


@pytest.mark.parametrize("make", [lambda: make_formation_env(num_envs=32, leader_policy=PursuitLeader()),
                                  lambda: make_leader_env(num_envs=32)], ids=["formation", "leader"])
def test_row_merge_equals_torchrl_where_merge(make):
    from torchrl.envs.utils import _update_during_reset
    from hhypidrl.envs._reset_merge import merge_reset_rows, partial_reset_rows
    env = make()
    nxt, reset = _partial_reset_inputs(env, [3, 17, 30], 32)
    snapshot = nxt.clone()
    ref = _update_during_reset(reset.clone(), nxt.clone(), env.reset_keys)
    rows = partial_reset_rows(nxt, env.reset_keys)
    assert rows.tolist() == [3, 17, 30]
    out = merge_reset_rows(nxt.clone(False), reset, rows, env.reset_keys)
    assert set(out.keys(True, True)) == set(ref.keys(True, True))
    for key in ref.keys(True, True):
        assert torch.equal(out.get(key), ref.get(key)), key
    assert torch.equal(out["only_in_input"][rows], torch.zeros(3, 5))
    assert torch.equal(out["only_in_reset"].sum(-1), torch.isin(torch.arange(32), rows).float() * 2)
    for key in snapshot.keys(True, True):  # out of place: the input's tensors are untouched
        assert torch.equal(nxt.get(key), snapshot.get(key)), key


def test_row_merge_leaves_full_and_missing_resets_to_torchrl():
    from hhypidrl.envs._reset_merge import partial_reset_rows
    env = make_leader_env(num_envs=4)
    td = env.reset()
    assert partial_reset_rows(td, env.reset_keys) is None
    td.set("_reset", torch.ones(4, 1, dtype=torch.bool))
    assert partial_reset_rows(td, env.reset_keys) is None
    td.set("_reset", torch.tensor([[False], [True], [False], [False]]))
    assert partial_reset_rows(td, env.reset_keys).tolist() == [1]


def test_compiled_step_matches_eager_step():
    from hhypidrl.config import FormationEnvConfig
    cfg = FormationEnvConfig()
    cfg = cfg.replace(world=cfg.world.replace(max_steps=10))  # truncations: resets inside the window
    envs = [make_formation_env(cfg, num_envs=8, seed=5, leader_policy=PursuitLeader(), compile_step=c)
            for c in (False, True)]
    actions = torch.rand(25, 8, 3, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    outs = []
    for env in envs:
        td, steps = env.reset(), []
        with torch.no_grad():
            for a in actions:
                td.set(("followers", "action"), a)
                out, td = env.step_and_maybe_reset(td)
                steps.append(out["next"].select(("followers", "observation"), ("followers", "reward"), "done"))
        outs.append(torch.stack(steps))
    assert outs[0]["done"].any()  # resets happened inside the window
    assert torch.equal(outs[0]["done"], outs[1]["done"])
    for key in (("followers", "observation"), ("followers", "reward")):
        torch.testing.assert_close(outs[1][key], outs[0][key], rtol=1e-4, atol=1e-4)


def test_raw_env_reset_merge_equals_torchrl_reset_processing():
    from torchrl.envs import EnvBase
    env = FormationEnv(batch_size=[6], leader_policy=PursuitLeader())
    nxt, _ = _partial_reset_inputs(env, [0, 4], 6)
    with torch.no_grad():
        fresh = env._reset(nxt.select(*env.reset_keys).clone())
    ours = env._reset_proc_data(nxt.clone(False), fresh.clone())
    ref = EnvBase._reset_proc_data(env, nxt.clone(False), fresh.clone())
    assert set(ours.keys(True, True)) == set(ref.keys(True, True))
    for key in ref.keys(True, True):
        assert torch.equal(ours.get(key), ref.get(key)), key
