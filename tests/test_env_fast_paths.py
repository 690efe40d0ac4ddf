"""Regression tests for the performance rewrite of the env hot paths (issue 5).

Each fast path is pinned to the formula it replaced, and seeded rollouts to independent float64
references (no bit-exact digests: float32 sums differ in the last bits between CPUs).
"""
import numpy as np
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


def _random_rollout(env, key, shape, steps=120):
    g = torch.Generator().manual_seed(1)

    def policy(td):
        return td.set(key, torch.rand(*shape, generator=g) * 2 - 1)

    with torch.no_grad():
        return env.rollout(steps, policy, break_when_any_done=False)


def _leader_step_f64(pose, v, phi, target, action, cfg):
    """SPEC §1-2 re-derived in float64 numpy: one leader step and its paper/potential reward."""
    w, r, rw = cfg.world, cfg.robot, cfg.reward
    a, d = np.clip(action, -1.0, 1.0).T
    v1 = np.clip(v + a * r.max_accel * w.dt, 0.0, r.max_speed)
    dphi = r.max_steer_rate * w.dt
    phi1 = np.clip(phi + np.clip(d * r.max_steer - phi, -dphi, dphi), -r.max_steer, r.max_steer)
    x0, y0, th0 = pose.T
    x, y = x0 + v1 * np.cos(th0) * w.dt, y0 + v1 * np.sin(th0) * w.dt
    th = (th0 + v1 * np.tan(phi1) / r.wheelbase * w.dt + np.pi) % (2 * np.pi) - np.pi

    def dist_psi(px, py, pth):
        dx, dy = target[:, 0] - px, target[:, 1] - py
        return np.hypot(dx, dy), (np.arctan2(dy, dx) - pth + np.pi) % (2 * np.pi) - np.pi

    dist, psi = dist_psi(x, y, th)
    reached = dist < r.target_radius
    out = (x < 0) | (x > w.width) | (y < 0) | (y > w.height)
    r_dist, r_align = rw.dist_scale * np.exp(-rw.dist_decay * dist), rw.align_scale * np.maximum(0, 1 - np.abs(psi) / np.pi)
    if rw.mode == "potential":
        d0, p0 = dist_psi(x0, y0, th0)
        keep = ~(reached | out)
        r_dist = rw.gamma * keep * r_dist - rw.dist_scale * np.exp(-rw.dist_decay * d0)
        r_align = rw.gamma * keep * r_align - rw.align_scale * np.maximum(0, 1 - np.abs(p0) / np.pi)
    vmax = r.max_speed
    speed = np.where((v1 >= rw.speed_band_low * vmax) & (v1 <= rw.speed_band_high * vmax), rw.speed_gain * v1,
                     np.where(v1 < rw.stop_speed, rw.stop_penalty,
                              np.where(v1 <= rw.slow_fraction * vmax, rw.slow_penalty, 0.0)))
    reward = (r_dist + r_align + speed - rw.steer_coef * np.abs(phi1 - phi) + rw.time_penalty
              + rw.reach_bonus * reached + rw.boundary_penalty * (out & ~reached))
    return np.stack((x, y, th), -1), v1, phi1, reward, reached | out


@pytest.mark.parametrize("mode", ["paper", "potential"])
def test_leader_seeded_rollout_matches_float64_reference(mode):
    """Every step of a seeded 8-world rollout equals SPEC §2 recomputed in float64 from the step's input."""
    d = LeaderEnvConfig().to_dict()
    cfg = LeaderEnvConfig.from_dict({**d, "reward": {**d["reward"], "mode": mode}})
    ro = _random_rollout(make_leader_env(cfg, num_envs=8, seed=3), "action", (8, 2))
    f64 = lambda key: ro[key].double().numpy()  # noqa: E731
    checked = reached = 0
    for t in range(ro.shape[1]):
        pose, v1, phi1, reward, term = _leader_step_f64(f64("pose")[:, t], f64("speed")[:, t, 0],
                                                        f64("steer")[:, t, 0], f64("target")[:, t],
                                                        f64("action")[:, t], cfg)
        dth = (f64(("next", "pose"))[:, t, 2] - pose[:, 2] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(f64(("next", "pose"))[:, t, :2], pose[:, :2], atol=1e-4)
        np.testing.assert_allclose(dth, 0.0, atol=1e-4)
        np.testing.assert_allclose(f64(("next", "speed"))[:, t, 0], v1, atol=1e-5)
        np.testing.assert_allclose(f64(("next", "steer"))[:, t, 0], phi1, atol=1e-5)
        np.testing.assert_allclose(f64(("next", "reward"))[:, t, 0], reward, rtol=1e-5, atol=1e-3)
        assert (ro["next", "terminated"][:, t, 0].numpy() == term).all()
        checked, reached = checked + 8, reached + int(term.sum())
    assert checked == 960 and reached >= 1  # some episodes end inside the window, so resets are covered


@pytest.mark.parametrize("seed", [3, 4])
def test_formation_seeded_rollout_matches_numpy_reference(seed):
    """Eight seeded worlds under random residuals follow the independent numpy env step by step
    (benchmarks/numpy_formation_env.py, float64) until each world's first episode ends."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from numpy_formation_env import NumpyFormationEnv

    env = make_formation_env(num_envs=8, seed=seed, leader_policy=PursuitLeader())
    td = env.reset()
    refs = []
    for i in range(8):
        ref = NumpyFormationEnv()
        obs = ref.set_state(td["leader_pose"][i].tolist(), td["leader_target"][i].tolist(),
                            td["followers", "position"][i].tolist())
        np.testing.assert_allclose(obs, td["followers", "observation"][i].numpy(), atol=1e-5)
        refs.append(ref)
    live = np.ones(8, bool)
    actions = torch.rand(120, 8, 3, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    steps = 0
    with torch.no_grad():
        for a in actions:
            td.set(("followers", "action"), a)
            out, td = env.step_and_maybe_reset(td)
            nxt = out["next"]
            for i in np.flatnonzero(live):
                obs, reward, term, trunc, _ = refs[i].step(a[i].numpy())
                np.testing.assert_allclose(nxt["followers", "position"][i].numpy(), refs[i].p, atol=1e-3)
                np.testing.assert_allclose(obs, nxt["followers", "observation"][i].numpy(), atol=1e-3)
                np.testing.assert_allclose(reward, nxt["followers", "reward"][i, :, 0].numpy(), rtol=1e-3, atol=1e-3)
                assert term == bool(nxt["terminated"][i, 0])
                steps += 1
                live[i] = not (term or trunc)
    assert steps >= 8 * 40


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
