"""Whole-episode plans for the min-time leader: a beam search over its move grid (issue 19)."""
import math

import pytest
import torch
from _recipes import SMALL_TABLE as SMALL
from tensordict import TensorDict

from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import BeamPlanConfig, ConfigError, LeaderConfig, LeaderEnvConfig, WallShieldConfig, WorldConfig
from hhypidrl.kinematics import ackermann_step
from hhypidrl.leader_relaxation import SlotLimit
from hhypidrl.min_time import min_time_table
from hhypidrl.min_time_plan import beam_plan
from hhypidrl.observations import leader_raw_observation, normalize_leader_observation

LINE = torch.tensor([(-2.0, 0.0), (-4.0, 0.0), (-6.0, 0.0)], dtype=torch.float64)
LIMITED = SlotLimit(max_change=0.2, hold_share=1.0)   # a_f = 2 m/s^2 on the line
ROBOT, WORLD = LeaderConfig(), WorldConfig()
DT = WORLD.dt
SHIELD = WallShieldConfig(circles=2, directions=360)


@pytest.fixture(scope="module")
def table():
    return min_time_table(LINE, LIMITED, speed_steps=3, steer_steps=3, bearing_bins=36, dist_bins=32, max_dist=16.0,
                          max_iters=80)


def _plan(table, pose, target, **kw):
    B = pose.shape[0]
    kw = {"width": 30, "max_steps": 200, "world_width": WORLD.width, "world_height": WORLD.height, **kw}
    return beam_plan(table, torch.full((B,), table.grid.rest), pose[:, 0], pose[:, 1], pose[:, 2], target, **kw)


def _drive_moves(table, pose, moves):
    """Poses ``[T + 1, 3]`` of the moves ``moves [T]`` from rest at ``pose``, driven through the env's own
    kinematics by the normalised actions each move asks for."""
    g, n_phi = table.grid, table.grid.angles.numel()
    x, y, th = (torch.tensor([float(c)]) for c in pose)
    v, phi, s = torch.zeros(1), torch.zeros(1), int(g.rest)
    out = [torch.cat((x, y, th))]
    for k in moves.tolist():
        nxt = int(g.successor[s, k])
        v1, p1 = float(g.speeds[nxt // n_phi]), float(g.angles[nxt % n_phi])
        accel = torch.tensor([(v1 - float(v)) / (ROBOT.max_accel * DT)]).clamp(-1, 1)
        x, y, th, v, phi = ackermann_step(x, y, th, v, phi, accel, torch.tensor([p1 / ROBOT.max_steer]), dt=DT,
                                          wheelbase=ROBOT.wheelbase, max_speed=ROBOT.max_speed,
                                          max_accel=ROBOT.max_accel, max_steer=ROBOT.max_steer,
                                          max_steer_rate=ROBOT.max_steer_rate)
        out.append(torch.cat((x, y, th)))
        s = nxt
    return torch.stack(out)


def test_a_straight_target_is_planned_in_the_closed_form_steps(table):
    """At rest facing a target ``D`` ahead, the fastest grid path speeds up at ``a_max`` to ``v_max`` and cruises:
    the first ``T`` with ``sum_t min(t a_max dt, v_max) dt > D - r`` (the line's slots allow it straight ahead)."""
    for dist in (4.0, 9.0, 13.0):
        plan = _plan(table, torch.tensor([[3.0, 10.0, 0.0]]), torch.tensor([[3.0 + dist, 10.0]]))
        covered, t = 0.0, 0
        while covered <= dist - ROBOT.target_radius:
            t += 1
            covered += min(t * ROBOT.max_accel * DT, ROBOT.max_speed) * DT
        assert int(plan.steps[0]) == t


def test_a_plan_driven_through_the_env_reaches_its_target_inside_the_world(table):
    """Targets behind and beside starts near the walls; each plan, driven through the env's kinematics, reaches
    its target at its last step (and not before) and keeps the margin inside the world at every step."""
    pose = torch.tensor([[2.5, 10.0, math.pi], [17.0, 3.0, -1.0], [10.0, 17.5, 1.5], [6.0, 6.0, 0.3]])
    target = torch.tensor([[8.0, 12.0], [9.0, 4.0], [12.0, 9.0], [14.0, 12.0]])
    plan = _plan(table, pose, target, margin=0.1, backups=MinTimeLeader(table, walls=SHIELD).backups)
    assert (plan.steps > 0).all()
    for b in range(4):
        T = int(plan.steps[b])
        assert (plan.moves[b, :T] >= 0).all() and (plan.moves[b, T:] == -1).all()
        path = _drive_moves(table, pose[b], plan.moves[b, :T])
        dist = (path[:, :2] - target[b]).norm(dim=-1)
        assert float(dist[-1]) < ROBOT.target_radius and (dist[:-1] >= ROBOT.target_radius - 1e-4).all()
        inside = torch.stack((path[:, 0], WORLD.width - path[:, 0], path[:, 1], WORLD.height - path[:, 1])).min()
        assert float(inside) >= 0.1 - 1e-4


def test_no_plan_within_max_steps_is_minus_one(table):
    plan = _plan(table, torch.tensor([[3.0, 10.0, 0.0]]), torch.tensor([[15.0, 10.0]]), max_steps=10)
    assert int(plan.steps[0]) == -1 and (plan.moves == -1).all()


def _env_at(pose, target):
    """The leader env and its state with every row at rest at ``pose [B, 3]``, heading for ``target [B, 2]``."""
    from hhypidrl.envs.leader import AckermannNavEnv
    B = pose.shape[0]
    env = AckermannNavEnv(LeaderEnvConfig(), batch_size=(B,), seed=0)
    td = env.reset()
    td.set("pose", pose)
    td.set("target", target)
    td.set("speed", torch.zeros(B, 1))
    td.set("steer", torch.zeros(B, 1))
    return env, td


def _episode_steps(leader, pose, target, steps=300):
    """Steps each row of the leader env takes from rest at ``pose [B, 3]`` to ``target [B, 2]`` (``-1``: it left
    the world or ran out of steps), driven by ``leader`` through the normalised observation."""
    B = pose.shape[0]
    env, td = _env_at(pose, target)
    out = torch.full((B,), -1)
    over = torch.zeros(B, dtype=torch.bool)
    for t in range(1, steps + 1):
        raw = leader_raw_observation(td["pose"][:, 0], td["pose"][:, 1], td["pose"][:, 2], td["speed"][:, 0],
                                     td["target"])
        obs = torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), td["steer"] / ROBOT.max_steer), -1)
        td.set("action", leader(TensorDict({"observation": obs}, [B]))["action"])
        td = env.step(td)["next"]
        p = td["pose"]
        left = (p[:, 0] < 0) | (p[:, 0] > WORLD.width) | (p[:, 1] < 0) | (p[:, 1] > WORLD.height)
        out[~over & td["reached"][:, 0]] = t
        over |= td["reached"][:, 0] | left
        if over.all():
            break
    return out


def test_the_planned_leader_is_never_slower_and_drives_its_plans_in_the_env(table):
    """On the same starts the planned leader takes at most the steps of the same leader without plans; where it
    drives a plan, the env takes exactly the plan's steps."""
    g = torch.Generator().manual_seed(3)
    B = 12
    pose = torch.cat((4 + 12 * torch.rand(B, 2, generator=g), math.pi * (2 * torch.rand(B, 1, generator=g) - 1)), 1)
    target = 4 + 12 * torch.rand(B, 2, generator=g)
    greedy = _episode_steps(MinTimeLeader(table, walls=SHIELD), pose, target)
    planned_leader = MinTimeLeader(table, walls=SHIELD, beam=BeamPlanConfig(width=40))
    planned = _episode_steps(planned_leader, pose, target)
    assert (greedy > 0).all() and (planned > 0).all()
    assert (planned <= greedy).all()
    assert planned_leader.plans_made == B
    driven = (planned < greedy)
    assert planned_leader.plans_used >= int(driven.sum())
    kept = planned_leader._plans["length"][planned_leader._plan_of(target.double())]
    assert torch.equal(planned[driven], kept[driven])
    again = _episode_steps(planned_leader, pose, target)          # the same episodes again: the same plans
    assert torch.equal(again, planned) and planned_leader.plans_made == B


def test_the_planned_leader_is_a_function_of_its_observation(table):
    """Mid-episode, the same observations in another order, or a few of them, get the same actions: the follower
    env's preview asks the leader for its next steps from predicted states, in batches of its own."""
    g = torch.Generator().manual_seed(4)
    B = 8
    pose = torch.cat((4 + 12 * torch.rand(B, 2, generator=g), math.pi * (2 * torch.rand(B, 1, generator=g) - 1)), 1)
    target = 4 + 12 * torch.rand(B, 2, generator=g)
    leader = MinTimeLeader(table, walls=SHIELD, beam=BeamPlanConfig(width=40, replan=False))
    env, td = _env_at(pose, target)
    for _ in range(12):
        raw = leader_raw_observation(td["pose"][:, 0], td["pose"][:, 1], td["pose"][:, 2], td["speed"][:, 0],
                                     td["target"])
        obs = torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), td["steer"] / ROBOT.max_steer), -1)
        action = leader(TensorDict({"observation": obs}, [B]))["action"]
        td.set("action", action)
        td = env.step(td)["next"]
    assert leader.plans_used >= 1
    perm = torch.randperm(B, generator=g)
    assert torch.equal(leader(TensorDict({"observation": obs[perm]}, [B]))["action"], action[perm])
    assert torch.equal(leader(TensorDict({"observation": obs[2:5]}, [3]))["action"], action[2:5])
    assert leader.plans_made == B


@pytest.mark.parametrize("replan", [True, False])
def test_without_replan_only_each_rows_first_episode_is_planned(table, replan):
    """The evaluators roll every row on until all have finished once; the rows done first meet new targets."""
    from hhypidrl.agents.leader import accel_leader_env
    from hhypidrl.leader_eval import evaluate_leader
    leader = MinTimeLeader(table, walls=SHIELD, beam=BeamPlanConfig(width=10, replan=replan))
    _, config, _ = accel_leader_env("line", 2.0, None, "cpu")
    evaluate_leader(leader, episodes=6, seed=0, config=config)
    assert (leader.plans_made > 6) if replan else (leader.plans_made == 6)


def test_policy_steps_are_the_steps_the_env_takes(table):
    g = torch.Generator().manual_seed(5)
    B = 8
    pose = torch.cat((4 + 12 * torch.rand(B, 2, generator=g), math.pi * (2 * torch.rand(B, 1, generator=g) - 1)), 1)
    target = 4 + 12 * torch.rand(B, 2, generator=g)
    leader = MinTimeLeader(table, walls=SHIELD)
    own = leader.policy_steps(torch.full((B,), table.grid.rest), pose[:, 0], pose[:, 1], pose[:, 2], target, 300)
    assert torch.equal(own, _episode_steps(leader, pose, target))


@pytest.mark.parametrize("field, value", [("width", 0), ("max_steps", 0), ("position_cell", 0.0),
                                          ("heading_cell", 2.0), ("max_nodes", 0)])
def test_a_bad_beam_config_names_its_field(field, value):
    with pytest.raises(ConfigError, match=f"BeamPlanConfig.{field}"):
        BeamPlanConfig(**{field: value})


def test_the_leader_takes_only_a_beam_config(table):
    with pytest.raises(TypeError, match="BeamPlanConfig"):
        MinTimeLeader(table, beam=100)


def test_the_recipe_drives_the_planned_leader_and_records_it(small_line_table):
    from _recipes import load_recipe
    out = load_recipe("min_time_leader").main(SMALL + ["--table", str(small_line_table), "--walls", "--beam", "8"])
    plans = out["beam"]["plans"]
    assert out["beam"]["width"] == 8 and plans["made"] >= 4 and plans["paired_on_both_successes"]["slower"] == 0
    assert out["min_time_leader"]["episodes"] == 4


def test_the_beam_with_the_escape_is_one_line(small_line_table, capsys):
    from _recipes import load_recipe, one_error_line
    line = one_error_line(load_recipe("min_time_leader"), SMALL + ["--table", str(small_line_table), "--beam",
                                                                   "--escape"], capsys)
    assert "--beam" in line and "--escape" in line


def test_the_follower_recipes_drive_the_planned_leader_and_record_it(small_line_table, tmp_path):
    from _recipes import load_recipe
    base = ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--episodes", "2",
            "--leader-table", str(small_line_table), "--walls", "--beam", "8"]
    ev = load_recipe("evaluate_followers").main(base + ["--controller", "ff+pd", "--no-figures"])
    assert ev["leader_beam"]["width"] == 8 and ev["episodes"] == 2
    rows = load_recipe("tracking_bound").main(["--leader", "formation-aware", "--formations", "line",
                                               "--follower-accel", "2", "--accel-leader", "--episodes", "2",
                                               "--leader-table", str(small_line_table), "--beam", "8",
                                               "--plan-iters", "0", "--iters", "20", "--out", str(tmp_path / "b")])
    assert rows[0]["leader_beam"]["width"] == 8


def test_the_free_space_benchmark_rolls_the_env_s_steps_on_the_grid(tmp_path):
    """``benchmarks/grid_free_space.py``: the grid rollout of the table's leader takes the env's steps on every
    episode the env leader finishes (a table that finishes some, solved in seconds)."""
    import importlib.util
    from pathlib import Path

    from _recipes import load_recipe
    table_file = tmp_path / "t.pt"
    load_recipe("min_time_leader").main(["--formation", "line", "--follower-accel", "2", "--episodes", "2",
                                         "--speed-steps", "2", "--steer-steps", "2", "--bearing-bins", "36",
                                         "--dist-bins", "24", "--max-iters", "150", "--no-progress", "--device", "cpu",
                                         "--table", str(table_file)])
    spec = importlib.util.spec_from_file_location(
        "grid_free_space", Path(__file__).resolve().parents[1] / "benchmarks" / "grid_free_space.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.main(["--formation", "line", "--follower-accel", "2", "--leader-table", str(table_file),
                      "--episodes", "6", "--json", str(tmp_path / "g.json")])
    finished = round(out["env"]["success_rate"] * 6)
    assert finished >= 1 and out["grid_equals_env_on_successes"] == finished
    assert out["lost"]["episodes"] == 6 - finished and (tmp_path / "g.json").exists()
