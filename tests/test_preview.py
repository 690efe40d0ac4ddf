"""The preview follower law (hhypidrl.preview, ``ControlConfig.preview_horizon``; issue 19): its batched ADMM solver
against the certified floor's cvxpy problem, hand-solvable cases, and the law in the env against the cvxpy receding
follower of ``accel_floor.receding_horizon_errors`` on the same episode.

Tolerances: the ADMM runs a fixed number of iterations, so its first velocity is within a few mm/s of Clarabel's
(printed by the test; asserted as 1e-2 m/s near the slot, 2e-2 m/s from a spawn-like start), and so is the
velocity on a slot already tracked (the optimum has zero error, where the error's norm has no gradient: measured
5e-3 m/s); the window's extrapolation is exact."""
from pathlib import Path

import numpy as np
import pytest
from _recipes import load_recipe
import torch
from torchrl.envs.utils import check_env_specs

from hhypidrl.accel_floor import _Socp, receding_horizon_errors
from hhypidrl.agents.followers import load_follower_policy
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import ConfigError, ControlConfig, DisturbanceConfig, FollowerConfig, FormationEnvConfig
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.control import hm_drl_command
from hhypidrl.envs import FormationEnv
from hhypidrl.geometry import rotate
from hhypidrl.preview import preview_plan, preview_window
from hhypidrl.training.followers import FollowerTrainer

V, DT, A_F = 5.4, 0.1, 2.0


def _windows(n=24, t=30, seed=0, off=0.15, spin=0.3):
    """Slots driving arcs at up to 2.5 m/s, followers up to ``off`` m off their slot per axis, moving at the slot's
    start velocity plus up to ``spin`` m/s per axis."""
    g = torch.Generator().manual_seed(seed)
    speed, rate = 2.5 * torch.rand(n, 1, generator=g), 2 * torch.rand(n, 1, generator=g) - 1
    ang = rate * DT * torch.arange(1, t + 1.0)
    path = torch.stack((torch.cumsum(speed * torch.cos(ang) * DT, 1), torch.cumsum(speed * torch.sin(ang) * DT, 1)), -1)
    v0 = torch.cat((speed, torch.zeros_like(speed)), -1) + spin * (2 * torch.rand(n, 2, generator=g) - 1)
    return off * (2 * torch.rand(n, 2, generator=g) - 1), v0, path


@pytest.mark.parametrize("off, spin, tol, tail", [(0.15, 0.3, 1e-2, 1e-3), (0.5, 1.0, 2e-2, 2e-2)])
def test_the_admm_plan_matches_the_floors_socp(off, spin, tol, tail):
    """Near the slot (as the closed loop runs) and from a spawn-like start farther off, where the plan's tail (never
    sent: only the first velocity is) is a cm per step off the optimum."""
    p0, v0, path = _windows(off=off, spin=spin)
    socp = _Socp(path.shape[1])
    plan = preview_plan(p0, v0, path, V, A_F, DT)
    first, excess = [], []
    for i in range(p0.shape[0]):
        value, v_ref, _, _ = socp.solve((path[i] - p0[i]).double().numpy(), v0[i].double().numpy(),
                                        np.ones(path.shape[1]), V, A_F * DT, DT)
        first.append(float((plan[i, 0].double() - torch.from_numpy(np.asarray(v_ref[0]))).norm()))
        err = (p0[i].double() + DT * plan[i].double().cumsum(0) - path[i].double()).norm(dim=-1).sum()
        excess.append((float(err) - value) / path.shape[1])
    print(f"first velocity off by mean {np.mean(first):.1e}, max {max(first):.1e} m/s; error excess per step "
          f"max {max(excess):.1e} m")
    assert max(first) < tol and max(excess) < tail


def test_the_plan_keeps_the_speed_limit_exactly_and_the_acceleration_up_to_the_solver():
    """The speed split is returned, so the speed holds exactly; the acceleration holds up to ADMM's residual, which
    the actuator clips (measured: 2 % over near the slot, 16 % over 20 m behind it after 200 iterations)."""
    p0, v0, path = _windows(seed=1)
    for behind, over in ((0.0, 1.05), (20.0, 1.25)):
        plan = preview_plan(p0 + behind, v0, path, V, A_F, DT)
        assert float(plan.norm(dim=-1).max()) <= V * (1 + 1e-6)
        change = torch.diff(torch.cat((v0.unsqueeze(1), plan), 1), dim=1).norm(dim=-1)
        assert float(change.max()) <= A_F * DT * over


def test_a_slot_already_tracked_is_tracked_on():
    t, vel = 30, torch.tensor([1.3, -0.4])
    path = torch.tensor([2.0, 1.0]) + DT * torch.arange(1, t + 1.0)[:, None] * vel
    plan = preview_plan(torch.tensor([[2.0, 1.0]]), vel[None], path[None], V, A_F, DT)
    assert torch.allclose(plan[0], vel.expand(t, 2), atol=1e-2)


def test_a_parked_slot_far_ahead_is_approached_at_the_full_acceleration():
    path = torch.tensor([[[30.0, 0.0]]]).expand(1, 30, 2)
    plan = preview_plan(torch.zeros(1, 2), torch.zeros(1, 2), path, V, A_F, DT, iters=400)
    assert torch.allclose(plan[0, :3, 0], A_F * DT * torch.arange(1, 4.0), atol=5e-3)
    assert float(plan[0, :, 1].abs().max()) < 1e-3


def test_the_window_extrapolates_the_last_step_and_broadcasts_batches():
    ahead = torch.tensor([[1.0, 0.0], [2.0, 1.0]]).expand(3, 4, 2, 2)
    w = preview_window(ahead, torch.zeros(3, 4, 2), 3)
    assert w.shape == (3, 4, 5, 2)
    assert torch.equal(w[0, 0, 2:], torch.tensor([[3.0, 2.0], [4.0, 3.0], [5.0, 4.0]]))
    one = preview_window(torch.tensor([[[1.0, 1.0]]]), torch.tensor([[0.5, 0.0]]), 2)  # H = 1: from the slot now
    assert torch.equal(one[0], torch.tensor([[1.0, 1.0], [1.5, 2.0], [2.0, 3.0]]))
    assert preview_window(ahead, torch.zeros(3, 4, 2), 0) is ahead


def test_the_law_adds_the_residual_in_the_leader_frame_and_saturates_once():
    ctl = ControlConfig(preview_horizon=5, a_scaling=0.5)
    preview, action, theta = torch.tensor([[[1.0, 0.0]]]), torch.tensor([[[0.4, -1.0]]]), torch.tensor([0.5])
    zeros = torch.zeros(1, 1, 2)
    kw = dict(error=zeros, error_rate=zeros, leader_theta=theta, leader_v=torch.zeros(1), omega=torch.zeros(1),
              alpha=torch.zeros(1), offsets=torch.zeros(1, 2), dt=DT, follower=FollowerConfig())
    out = hm_drl_command(action=action, control=ctl, preview=preview, **kw)
    want = preview + rotate(0.5 * action, theta.unsqueeze(-1))
    assert torch.allclose(out["v_world"], want, atol=1e-6) and float(out["v_pd"].abs().max()) == 0.0
    off = hm_drl_command(action=action, control=ctl.replace(use_rl=False), preview=preview, **kw)
    assert torch.allclose(off["v_world"], preview, atol=1e-6)
    fast = hm_drl_command(action=action, control=ctl, preview=10 * preview, **kw)
    assert abs(float(fast["v_world"].norm()) - V) < 1e-4
    with pytest.raises(ValueError, match="needs preview"):
        hm_drl_command(action=action, control=ctl, **kw)


def _env_config(horizon=5, **control):
    return FormationEnvConfig(follower=FollowerConfig(max_accel=A_F),
                              control=ControlConfig(preview_horizon=horizon, ff_source="intent", use_rl=False,
                                                    **control))


def test_bad_preview_settings_are_named():
    with pytest.raises(ConfigError, match="needs an acceleration"):
        FormationEnvConfig(control=ControlConfig(preview_horizon=5))
    with pytest.raises(ConfigError, match="use_ff = use_pd = True"):
        ControlConfig(preview_horizon=5, use_pd=False)
    with pytest.raises(ConfigError, match="deterministic"):
        _env_config().replace(leader_deterministic=False)
    with pytest.raises(ConfigError, match="sensing"):
        _env_config().replace(disturbance=DisturbanceConfig(leader_delay=2))
    with pytest.raises(ConfigError, match="preview_horizon"):
        ControlConfig(preview_horizon=51)


def test_the_env_with_the_preview_law_passes_its_specs():
    check_env_specs(FormationEnv(_env_config(3), batch_size=[2], seed=0, leader_policy=PursuitLeader()))


def test_the_env_law_is_the_receding_follower_of_the_floor_study():
    """Followers do not move the leader, so the desired path of an episode is known in advance: the env's preview
    law must drive the velocities that the cvxpy receding follower drives on that path (same window, same start),
    while the window lies inside the episode."""
    h, m, steps = 4, 6, 25
    gentle = PursuitLeader(cruise_speed=1.0, steer_gain=0.5)        # slots the followers can hold at a_f = 2
    env = FormationEnv(_env_config(h, preview_extrapolate=m), batch_size=[1], seed=3, leader_policy=gentle)
    td = env.rollout(steps + h, break_when_any_done=False)
    assert not bool(td.get(("next", "done")).any())
    n = env.n_followers
    p0 = td.get(("followers", "position"))[0, 0]                                          # [N, 2] at the start
    desired = td.get(("next", "followers", "desired_position"))[0].transpose(0, 1).double()  # [N, T, 2]
    valid = torch.ones(n, desired.shape[1], dtype=torch.bool)
    ref = receding_horizon_errors(p0.double(), torch.zeros(n, 2, dtype=torch.float64), desired, valid, V, A_F, DT,
                                  horizon=h, extrapolate=m)
    got = td.get(("next", "followers", "velocity"))[0].transpose(0, 1)  # [N, T, 2]
    gap = (got[:, :steps].double() - ref["velocity"][:, :steps]).norm(dim=-1)
    err = td.get(("next", "followers", "position_error"))[0, :steps, :, 0].T.double()
    p_ref = p0.double().unsqueeze(1) + DT * ref["velocity"].cumsum(1)
    err_ref = (p_ref - desired).norm(dim=-1)[:, :steps]
    print(f"velocity gap max {float(gap.max()):.1e} m/s, mean error {float(err.mean()):.4f} vs {float(err_ref.mean()):.4f} m")
    assert float(gap.max()) < 5e-2 and abs(float(err.mean() - err_ref.mean())) < 2e-3


def test_a_residual_trained_on_the_preview_law_is_tested_on_it(tmp_path):
    cfg = FollowerSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, max_frames=64, max_minutes=0.0,
                            batch_size=16, buffer_size=1000, eval_every_frames=64, eval_episodes=2, hidden=16,
                            critic_warmup_updates=1)
    base = _env_config(3, preview_extrapolate=4)
    env_cfg = base.replace(control=base.control.replace(use_rl=True, a_scaling=0.3, preview_iters=20))
    FollowerTrainer(tmp_path / "run", cfg, env_cfg, seed=0, progress=False,
                    leader_policy=PursuitLeader(cruise_speed=1.0, steer_gain=0.5)).run()
    control = load_follower_policy(tmp_path / "run" / "best.pt").residual_control(ControlConfig())
    assert (control.preview_horizon, control.preview_extrapolate, control.preview_iters) == (3, 4, 20)


def test_the_kept_plan_is_where_the_leader_goes():
    """``leader_preview`` after each step holds the leader's next ``H - 1`` states, grown by one step each step from
    the last one's: they must be the states the leader then reaches (its plan is its own deterministic policy)."""
    h, steps = 4, 20
    env = FormationEnv(_env_config(h), batch_size=[2], seed=1, leader_policy=PursuitLeader(cruise_speed=1.0))
    td = env.rollout(steps, break_when_any_done=False)
    assert not bool(td.get(("next", "done")).any())
    nxt = td.get("next")
    actual = torch.cat((nxt.get("leader_pose"), nxt.get("leader_speed"), nxt.get("leader_steer")), -1)  # [B, T, 5]
    kept = nxt.get("leader_preview")                                                                 # [B, T, H-1, 5]
    for t in range(steps - h):
        assert torch.allclose(kept[:, t], actual[:, t + 1:t + h], atol=1e-5)


def test_the_recipe_runs_the_law_behind_a_leader_planning_for_more(tmp_path):
    """``evaluate_followers.py --preview H --leader-accel A_L``: the followers keep ``--follower-accel``, the leader's
    limit plans for ``A_L``, and the law is the preview's."""
    out = load_recipe("evaluate_followers").main(
        ["--leader", "formation-aware", "--formation", "triangle", "--follower-accel", "2", "--leader-accel", "2.5",
         "--preview", "3", "--episodes", "2", "--seed", "0", "--json", str(tmp_path / "e.json")])
    assert Path(out["figure"]).name == "ffpd_preview3_triangle.png", "a preview run's figure names its law"
    cfg = out["config"]
    assert (cfg["follower"]["max_accel"], cfg["feasibility"]["follower_max_accel"]) == (2.0, 2.5)
    assert cfg["control"]["preview_horizon"] == 3 and out["episodes"] == 2 and out["accel_p95"] <= 2.0 + 1e-4
