"""Certified tracking bounds (hhypidrl.oracle) against problems with a known optimum."""
import math

import pytest
from _recipes import load_recipe
import torch

from hhypidrl.oracle import dual_bound, greedy_pursuit, tracking_bounds

R, T = 0.5, 20


def test_straight_path_faster_than_the_limit_has_error_r_t():
    # desired runs away at 2r per step from the start: best is to chase at full speed, e_t = r t
    d = torch.stack((2 * R * torch.arange(1, T + 1.0), torch.zeros(T)), -1).unsqueeze(0)
    b = tracking_bounds(torch.zeros(1, 2), d, torch.ones(1, T, dtype=torch.bool), R, iters=4000)
    best = R * T * (T + 1) / 2
    assert float(b["lower"]) <= best + 1e-9 <= float(b["upper"]) + 2e-9
    assert float(b["upper"]) == pytest.approx(best) and float(b["lower"]) == pytest.approx(best, rel=0.01)


def test_fixed_target_is_reached_at_full_speed_and_masked_steps_do_not_count():
    d = torch.tensor([3.0, 0.0]).expand(T, 2).unsqueeze(0)
    valid = torch.ones(1, T, dtype=torch.bool)
    b = tracking_bounds(torch.zeros(1, 2), d, valid, R, iters=2000)
    assert float(b["lower"]) == pytest.approx(2.5 + 2.0 + 1.5 + 1.0 + 0.5, abs=1e-6)
    valid[:, 3:] = False                                            # only e_1..e_3 = 2.5, 2, 1.5
    b = tracking_bounds(torch.zeros(1, 2), d, valid, R, iters=2000)
    assert float(b["lower"]) == pytest.approx(6.0, abs=1e-6) and float(b["upper"]) == pytest.approx(6.0, abs=1e-6)


def test_cutting_corners_beats_greedy_pursuit_on_a_fast_circle():
    th = 0.5 * torch.arange(1, T + 1.0)
    d = torch.stack((2 * torch.cos(th), 2 * torch.sin(th)), -1).unsqueeze(0)
    p0 = torch.tensor([[2.0, 0.0]])
    b = tracking_bounds(p0, d, torch.ones(1, T, dtype=torch.bool), R, iters=2000)
    assert float(b["upper"]) - float(b["lower"]) < 1e-6 and float(b["upper"]) < 0.8 * float(b["greedy"])
    steps = greedy_pursuit(p0, d, R)
    assert float(steps.norm(dim=-1).max()) <= R + 1e-12


def test_any_multiplier_gives_a_lower_bound():
    g = torch.Generator().manual_seed(0)
    p0, d = torch.randn(8, 2, generator=g), torch.randn(8, T, 2, generator=g).cumsum(1)
    valid = torch.ones(8, T, dtype=torch.bool)
    achieved = (p0.unsqueeze(1) + greedy_pursuit(p0, d, R).cumsum(1) - d).norm(dim=-1).sum(-1)
    for _ in range(5):
        lam = 3 * torch.randn(8, T, 2, generator=g)                 # projected inside: still a bound
        assert bool((dual_bound(lam, p0, d, valid, R) <= achieved + 1e-9).all())


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="step"):
        tracking_bounds(torch.zeros(1, 2), torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool), 0.0)
    with pytest.raises(ValueError, match="shapes"):
        tracking_bounds(torch.zeros(2, 2), torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool), R)


def _recipe():
    return load_recipe("tracking_bound")


def test_recipe_bounds_sit_below_ff_pd_on_real_episodes(tmp_path):
    (row,) = _recipe().main(["--formations", "triangle", "--episodes", "4", "--iters", "200", "--authority", "1",
                             "--plan-iters", "5", "--out", str(tmp_path)])
    assert row["lower"] <= row["upper"] + 1e-9 <= row["greedy"] + 2e-9 and row["upper"] < row["ff_pd"]
    assert math.isfinite(row["lower"]) and [q["a_scaling"] for q in row["preview"]] == [1.0]
    planned = row["planned"]
    # five Adam steps already lower the error; the env replay measures what the simulation predicted
    assert planned["avg_pos_err"] < row["ff_pd"] and planned["avg_pos_err"] == pytest.approx(
        planned["simulated_avg_pos_err"], abs=1e-4)
    assert (tmp_path / "bound.md").read_text().count("| triangle |") == 3


@pytest.mark.parametrize("ff_source", ["backward", "intent"])
def test_simulated_followers_match_the_env(ff_source):
    """simulate_hybrid_followers with a zero residual reproduces the env's FF + PD rollout, on either feed-forward."""
    from hhypidrl.agents.leader import load_leader_policy
    from hhypidrl.oracle import simulate_hybrid_followers
    from hhypidrl.tracking_floor import floor_config, floor_episodes
    cfg = floor_config("line", ff_source=ff_source)
    ep = floor_episodes(cfg, 3, 5, load_leader_policy())
    p = simulate_hybrid_followers(torch.zeros_like(ep["leader_path"]["desired"]), ep["start"], ep["leader_path"],
                                  ep["offsets"], cfg.world.dt, cfg.control, cfg.follower)
    err = ((p - ep["leader_path"]["desired"]).norm(dim=-1).mean(-1) * ep["valid"]).sum(-1) / ep["valid"].sum(-1)
    ffpd = (ep["pos_err"] * ep["valid"]).sum(-1) / ep["valid"].sum(-1)
    assert torch.allclose(err.float(), ffpd, atol=1e-5)


def test_intent_ff_pd_row_is_what_evaluate_followers_measures(tmp_path):
    """``--ff-source intent``: the recipe's FF + PD (collisions off) is ``evaluate_followers.py --ff-source intent``
    on the same episodes (collisions on; none happen behind the formation-aware leader), and differs from backward."""
    ef = load_recipe("evaluate_followers")
    common = ["--leader", "formation-aware", "--episodes", "4", "--seed", "3"]
    rows = {ff: _recipe().main(common + ["--formations", "triangle", "--iters", "5", "--authority", "1",
                                         "--plan-iters", "0", "--ff-source", ff]) for ff in ("backward", "intent")}
    ref = ef.main(common + ["--formation", "triangle", "--controller", "ff+pd", "--ff-source", "intent",
                            "--no-figures"])
    assert ref["collided_rate"] == 0.0 and rows["intent"][0]["ff_source"] == "intent"
    assert rows["intent"][0]["ff_pd"] == pytest.approx(ref["avg_pos_err"], abs=1e-6)
    assert abs(rows["backward"][0]["ff_pd"] - ref["avg_pos_err"]) > 0.01
    # the floor is the leader's, whatever the feed-forward
    assert rows["intent"][0]["lower"] == rows["backward"][0]["lower"]


@pytest.mark.parametrize("kappa, ff_source", [(None, "backward"), (0.6, "backward"), (0.6, "intent")])
def test_preview_residual_predicts_the_leader_exactly(kappa, ff_source):
    # with unlimited authority and speed, the deadbeat preview residual lands every follower on its slot,
    # also when the leader's action is limited for the formation (the residual runs the same limited step) and
    # on the intent feed-forward (it subtracts the env's own feed-forward)
    from hhypidrl.agents.leader import load_leader_policy
    from hhypidrl.config import FeasibilityConfig, FormationConfig
    from hhypidrl.envs import make_formation_env
    from hhypidrl.oracle_residuals import PreviewResidual
    feas = None if kappa is None else FeasibilityConfig(enabled=True, kappa=kappa,
                                                        formation=FormationConfig(name="triangle"))
    from hhypidrl.tracking_floor import floor_config
    cfg = floor_config("triangle", feas, a_scaling=1e4, ff_source=ff_source)
    cfg = cfg.replace(follower=cfg.follower.replace(max_speed=1e4))
    env = make_formation_env(cfg, num_envs=3, leader_policy=load_leader_policy())
    env.set_seed(0)
    td = env.reset()
    assert float(td["followers", "position_error"].max()) > 0.05          # spawned off the slots
    policy = PreviewResidual(env)
    for _ in range(5):
        td = env.step(policy(td))["next"]
        assert float(td["followers", "position_error"].max()) < 1e-3


def test_open_loop_residual_replays_its_sequence_by_step_count():
    from tensordict import TensorDict
    from hhypidrl.oracle_residuals import OpenLoopResidual
    actions = torch.arange(2 * 3 * 1 * 2, dtype=torch.float64).reshape(2, 3, 1, 2)
    td = TensorDict({"step_count": torch.tensor([[0], [5]])}, batch_size=[2])
    out = OpenLoopResidual(actions)(td)["followers", "action"]
    # world 0 at step 0, world 1 past the end: its last action
    assert torch.equal(out, torch.stack((actions[0, 0], actions[1, 2])).float())


def test_floor_episodes_are_the_worlds_the_controllers_get():
    """The spawn redraws followers that start in collision: with collisions switched off for the floor's rollout it
    would keep them (world 120 of these 200), so the floor starts from the reset of the env with collisions on."""
    from hhypidrl.agents.scripted import PursuitLeader
    from hhypidrl.envs import make_formation_env
    from hhypidrl.tracking_floor import floor_config, floor_episodes
    cfg = floor_config("line")
    ep = floor_episodes(cfg, 200, 0, PursuitLeader())
    tested = make_formation_env(cfg, num_envs=200, leader_policy=PursuitLeader())
    tested.set_seed(0)
    p0 = tested.reset()["followers", "position"]
    assert torch.equal(ep["p0"], p0)
    off = cfg.replace(follower=cfg.follower.replace(collide_follower=0.0, collide_leader=0.0))
    untested = make_formation_env(off, num_envs=200, leader_policy=PursuitLeader())
    untested.set_seed(0)
    moved = (untested.reset()["followers", "position"] != p0).any(-1).any(-1)
    assert moved.sum() >= 1
