"""The leader's minimum-time table and the scripted leader that drives by it (issue 19)."""
import json
import math
from pathlib import Path

import pytest
import torch
from _recipes import SMALL_TABLE as SMALL
from tensordict import TensorDict

from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import LeaderConfig, LeaderEnvConfig, WorldConfig
from hhypidrl.leader_relaxation import SlotLimit, move_grid, physical_limit
from hhypidrl.min_time import _interpolate, min_time_table, reachable_states, target_after_move
from hhypidrl.observations import leader_raw_observation, normalize_leader_observation

LINE = torch.tensor([(-2.0, 0.0), (-4.0, 0.0), (-6.0, 0.0)], dtype=torch.float64)
FREE = SlotLimit(max_change=1e3)                 # never binds
ROBOT, WORLD = LeaderConfig(), WorldConfig()
DT = WORLD.dt


def _ramp_steps(dist: float, radius: float = ROBOT.target_radius) -> int:
    """Steps from rest straight at the target, accelerating at a_max up to v_max (Euler: moves with the new speed),
    until the distance is below the radius."""
    x, v, n = 0.0, 0.0, 0
    while dist - x >= radius:
        v = min(v + ROBOT.max_accel * DT, ROBOT.max_speed)
        x, n = x + v * DT, n + 1
    return n


def test_target_after_move_is_the_euler_step_seen_from_the_leader():
    dist, bearing = torch.tensor([5.0, 5.0, 2.0]), torch.tensor([0.0, 0.0, math.pi / 2])
    speed, turn = torch.tensor([1.0, 0.0, 2.0]), torch.tensor([0.0, 0.3, 0.1])
    d1, b1 = target_after_move(dist, bearing, speed, turn, DT)
    # straight ahead: 0.1 m closer; a turn on the spot: the bearing moves back by the turn; a target abeam: the
    # leader passes 0.2 m under it, then turns 0.1 rad toward it
    assert torch.allclose(d1, torch.tensor([4.9, 5.0, math.hypot(0.2, 2.0)]), atol=1e-6)
    assert torch.allclose(b1, torch.tensor([0.0, -0.3, math.atan2(2.0, -0.2) - 0.1]), atol=1e-6)


def test_reachable_states_are_closed_under_feasible_moves_and_shrink_with_the_limit():
    free = move_grid(LINE, FREE, ROBOT, DT, 1, 1)
    tight = move_grid(LINE, physical_limit(2.0, 5.4, DT), ROBOT, DT, 1, 1)
    assert reachable_states(free).all()
    seen = reachable_states(tight)
    assert seen[tight.rest] and 1 < int(seen.sum()) < seen.numel()
    assert seen[tight.successor[seen][tight.feasible[seen]]].all()


def test_interpolation_is_exact_for_a_bilinear_value_and_zero_inside_the_radius():
    nb, nd, radius, far = 36, 20, 0.5, 30.0
    u = torch.linspace(math.sqrt(radius), math.sqrt(far), nd)
    bearing = torch.arange(nb) * (2 * math.pi / nb) - math.pi
    value = (3.0 + 2.0 * bearing[:, None] + 5.0 * u[None, :]).expand(2, nb, nd).contiguous()
    value[1] *= 2
    d, b = torch.tensor([[4.0, 11.3, 0.3]]), torch.tensor([[0.25, -1.1, 0.0]])
    rows = torch.tensor([[1]])
    out = _interpolate(value, rows, d, b, radius, far)
    expect = 2 * (3.0 + 2.0 * b + 5.0 * d.sqrt())
    assert torch.allclose(out[0, :2], expect[0, :2], atol=1e-4)
    assert out[0, 2] == 0.0


@pytest.fixture(scope="module")
def free_table():
    return min_time_table(LINE, FREE, speed_steps=1, steer_steps=1, bearing_bins=36, dist_bins=48, max_dist=12.0)


@pytest.fixture(scope="module")
def free_curvature_table():
    return min_time_table(LINE, FREE, speed_steps=1, steer_steps=1, bearing_bins=36, dist_bins=48, max_dist=12.0,
                          grid="curvature")


DESIGN = SlotLimit(max_change=0.9 * 2.0 * DT, hold_share=0.5, max_slot_speed=0.9 * 5.4)    # a_f = 2, the margins


@pytest.mark.parametrize("limit, steps", [(physical_limit(2.0, 5.4, DT), 3), (DESIGN, 3), (DESIGN, 4)])
def test_the_curvature_grid_reaches_the_limit_in_speed_and_is_uniform_in_root_curvature(limit, steps):
    grid = move_grid(LINE, limit, ROBOT, DT, steps, 4, "curvature")
    uniform = move_grid(LINE, limit, ROBOT, DT, steps, 4)
    v, phi = grid.speeds, grid.angles
    reach = min(ROBOT.max_accel * DT, limit.max_change)
    dv = float(v[1] - v[0])
    assert float(v[0]) == 0.0 and math.isclose(float(v[-1]), ROBOT.max_speed)
    assert torch.allclose(v.diff(), torch.full_like(v.diff(), dv))
    # the coarsest spacing that fits the maximum speed: steps of it within the reach, steps of the next one not
    assert steps * dv <= reach + 1e-12 < steps * ROBOT.max_speed / (v.numel() - 2)
    root = torch.sign(phi) * torch.tan(phi).abs().sqrt()
    assert phi.numel() == uniform.angles.numel() and float(phi[grid.rest]) == 0.0
    assert torch.allclose(phi, -phi.flip(0)) and math.isclose(float(phi[-1]), ROBOT.max_steer)
    assert torch.allclose(root.diff(), torch.full_like(root.diff(), float(root[1] - root[0])))
    assert float(phi[grid.rest + 1]) < float(uniform.angles[uniform.rest + 1]) / 10


def test_the_curvature_grid_has_every_move_within_the_leaders_reach():
    grid = move_grid(LINE, FREE, ROBOT, DT, 3, 2, "curvature")
    n_phi = grid.angles.numel()
    v = grid.speeds.repeat_interleave(n_phi)
    phi = grid.angles.repeat(grid.speeds.numel())
    within = ((v[None, :] - v[:, None]).abs() <= ROBOT.max_accel * DT + 1e-9) & \
        ((phi[None, :] - phi[:, None]).abs() <= ROBOT.max_steer_rate * DT + 1e-9)       # brute force, [S, S]
    moves = torch.zeros_like(within)
    moves[torch.arange(v.numel())[:, None].expand_as(grid.successor)[grid.feasible], grid.successor[grid.feasible]] = 1
    assert torch.equal(moves, within)


def test_on_the_curvature_grid_a_fast_line_leader_can_steer():
    for kind, can in (("uniform", False), ("curvature", True)):
        grid = move_grid(LINE, DESIGN, ROBOT, DT, 3, 4, kind)
        iv = int((grid.speeds - 2.5).abs().argmin())
        s = iv * grid.angles.numel() + grid.rest
        nxt = grid.successor[s][grid.feasible[s]]
        assert bool((grid.angles[nxt % grid.angles.numel()] != 0).any()) == can, kind


def test_straight_ahead_without_a_binding_limit_takes_the_closed_form_ramp(free_table):
    rest = free_table.row_of[free_table.grid.rest]
    for dist in (3.0, 6.0, 10.0):
        steps = float(free_table.lookup(rest, torch.tensor(dist), torch.tensor(0.0)))
        assert abs(steps - _ramp_steps(dist)) <= 1.0, dist
    assert free_table.residual <= 1e-3


@pytest.mark.parametrize("lookahead", [1, 2])
@pytest.mark.parametrize("kind", ["uniform", "curvature"])
def test_the_leader_drives_the_env_to_a_target_ahead_in_the_ramp_steps(kind, lookahead, request):
    from hhypidrl.envs.leader import AckermannNavEnv
    free_table = request.getfixturevalue("free_table" if kind == "uniform" else "free_curvature_table")
    env = AckermannNavEnv(LeaderEnvConfig(), batch_size=(2,), seed=0)
    td = env.reset()
    pose = torch.tensor([[3.0, 5.0, 0.0], [3.0, 5.0, math.pi / 2]])
    target = torch.tensor([[9.0, 5.0], [3.0, 11.0]])                 # 6 m straight ahead of both
    td.set("pose", pose)
    td.set("target", target)
    leader = MinTimeLeader(free_table, lookahead=lookahead)
    steps = torch.zeros(2, dtype=torch.long)
    for n in range(1, 60):
        raw = leader_raw_observation(td["pose"][:, 0], td["pose"][:, 1], td["pose"][:, 2], td["speed"][:, 0],
                                     td["target"])
        obs = torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), td["steer"] / ROBOT.max_steer), -1)
        td.set("action", leader(TensorDict({"observation": obs}, [2]))["action"])
        td = env.step(td)["next"]
        steps = torch.where((steps == 0) & td["reached"][:, 0], torch.full_like(steps, n), steps)
        if (steps > 0).all():
            break
    assert (steps > 0).all()
    assert (steps - _ramp_steps(6.0)).abs().max() <= 1


def _observation(v: float, phi: float, dist: float, bearing: float) -> torch.Tensor:
    """The leader's normalised observation ``[1, 9]`` at (10, 10) heading 0, speed ``v``, steering ``phi``, the
    target ``dist`` away at ``bearing``."""
    one = lambda x: torch.tensor([x])  # noqa: E731
    target = torch.tensor([[10.0 + dist * math.cos(bearing), 10.0 + dist * math.sin(bearing)]])
    raw = leader_raw_observation(one(10.0), one(10.0), one(0.0), one(v), target)
    return torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), one(phi / ROBOT.max_steer)[:, None]), -1)


def test_the_two_move_lookahead_takes_the_best_pair_of_moves():
    """``lookahead = 2`` against a brute force over every feasible pair of moves, one start at a time: the first
    move it takes scores (steps left after it) the fewest of any first move, where a first move that reaches the
    target scores 0 and one with no feasible second move scores the table's ``V`` after it."""
    table = min_time_table(LINE, physical_limit(2.0, 5.4, DT), speed_steps=2, steer_steps=2, bearing_bins=12,
                           dist_bins=12, max_dist=12.0, max_iters=30)
    leader, g = MinTimeLeader(table, lookahead=2), table.grid
    n_phi = g.angles.numel()
    gen = torch.Generator().manual_seed(3)
    starts = table.states[torch.randint(len(table.states), (40,), generator=gen)]

    def v_at(state: int, dist: float, bearing: float) -> float:
        return float(table.lookup(table.row_of[state], torch.tensor(dist), torch.tensor(bearing)))

    def carried(state: int, dist: float, bearing: float, k: int):
        nxt = int(g.successor[state, k])
        v1, p1 = float(g.speeds[nxt // n_phi]), float(g.angles[nxt % n_phi])
        d, b = target_after_move(torch.tensor(dist), torch.tensor(bearing), torch.tensor(v1),
                                 torch.tensor(v1 * math.tan(p1) / ROBOT.wheelbase * DT), DT)
        return nxt, v1, p1, float(d), float(b)

    def score(state: int, dist: float, bearing: float, k: int) -> float:
        nxt, _, _, d, b = carried(state, dist, bearing, k)
        if d < table.target_radius:
            return 0.0
        seconds = []
        for k2 in range(g.successor.shape[1]):
            if bool(g.feasible[nxt, k2]):
                nxt2, _, _, d2, b2 = carried(nxt, d, b, k2)
                seconds.append(1.0 + v_at(nxt2, d2, b2))
        return min(seconds) if seconds else v_at(nxt, d, b)

    def taken_score(policy, s: int, dist: float, bearing: float) -> float:
        v, phi = float(g.speeds[s // n_phi]), float(g.angles[s % n_phi])
        action = policy(TensorDict({"observation": _observation(v, phi, dist, bearing)}, [1]))["action"][0]
        v1, p1 = v + float(action[0]) * ROBOT.max_accel * DT, float(action[1]) * ROBOT.max_steer
        taken = [k for k in moves(s) if abs(carried(s, dist, bearing, k)[1] - v1) < 1e-4
                 and abs(carried(s, dist, bearing, k)[2] - p1) < 1e-4]
        assert taken
        return score(s, dist, bearing, taken[0])

    def moves(s: int) -> list[int]:
        return [k for k in range(g.successor.shape[1]) if bool(g.feasible[s, k])]

    greedy, greedy_off = MinTimeLeader(table), 0
    for i, s in enumerate(starts.tolist()):
        dist, bearing = 1.0 + 8.0 * float(torch.rand((), generator=gen)), float(torch.rand((), generator=gen)) * 6 - 3
        best = min(score(s, dist, bearing, k) for k in moves(s))
        assert taken_score(leader, s, dist, bearing) == pytest.approx(best, abs=1e-4), i
        greedy_off += taken_score(greedy, s, dist, bearing) > best + 1e-4
    assert greedy_off > 0, "the starts should include one where the greedy move is not the best pair's first"


def test_the_lookahead_is_one_or_two_moves(free_table):
    with pytest.raises(ValueError, match="lookahead must be 1 or 2"):
        MinTimeLeader(free_table, lookahead=3)


def test_the_leader_needs_the_steering_angle_in_its_observation(free_table):
    with pytest.raises(ValueError, match="index 8"):
        MinTimeLeader(free_table)(TensorDict({"observation": torch.zeros(2, 8)}, [2]))


def test_a_saved_table_is_reused_only_for_its_own_problem(free_table, tmp_path):
    from hhypidrl.min_time import load_table, save_table, table_meta
    res = dict(speed_steps=1, steer_steps=1, bearing_bins=36, dist_bins=48, max_dist=12.0)
    meta = table_meta(LINE, FREE, ROBOT, WORLD, **res)
    path = tmp_path / "t.pt"
    save_table(free_table, path, meta)
    back = load_table(path, meta, free_table.grid)
    assert torch.equal(back.value, free_table.value) and torch.equal(back.row_of, free_table.row_of)
    with pytest.raises(ValueError, match="dist_bins differ"):
        load_table(path, {**meta, "dist_bins": 64}, free_table.grid)
    torch.save({"value": -free_table.value, "iterations": 1, "residual": 0.0, "meta": meta}, path)
    with pytest.raises(ValueError, match="non-negative float32"):
        load_table(path, meta, free_table.grid)
    path.write_text("not a table")
    with pytest.raises(ValueError, match="not a saved min-time table"):
        load_table(path, meta, free_table.grid)


def test_a_table_keeps_its_grid_and_is_refused_for_another(free_curvature_table, tmp_path):
    from hhypidrl.min_time import load_table, save_table, table_meta
    res = dict(speed_steps=1, steer_steps=1, bearing_bins=36, dist_bins=48, max_dist=12.0)
    assert "grid" not in table_meta(LINE, FREE, ROBOT, WORLD, **res, grid="uniform")
    meta = table_meta(LINE, FREE, ROBOT, WORLD, **res, grid="curvature")
    path = tmp_path / "t.pt"
    save_table(free_curvature_table, path, meta)
    back = load_table(path, meta)
    assert torch.equal(back.grid.angles, free_curvature_table.grid.angles)
    assert torch.equal(back.value, free_curvature_table.value)
    with pytest.raises(ValueError, match="grid differ"):
        load_table(path, table_meta(LINE, FREE, ROBOT, WORLD, **res))




def test_recipe_drives_both_leaders_and_reuses_its_table(tmp_path, capsys):
    from _recipes import load_recipe
    mod = load_recipe("min_time_leader")
    table = tmp_path / "t.pt"
    out = mod.main(SMALL + ["--json", str(tmp_path / "s.json"), "--table", str(table), "--figure",
                            str(tmp_path / "s.png")])
    saved = json.loads((tmp_path / "s.json").read_text())
    assert saved["checkpoint"].endswith("leader_line_a2.pt") and saved["episodes"] == 4
    assert saved["table"]["iterations"] == 5 and table.exists() and (tmp_path / "s.png").stat().st_size > 0
    assert saved["learned_leader"]["episodes"] == saved["min_time_leader"]["episodes"] == 4
    for leader in ("min_time_leader", "learned_leader"):                 # every failure has one cause
        failed = saved[leader]["failures"]
        assert failed["left_world"] + failed["timed_out"] == round(4 * (1 - saved[leader]["success_rate"]))
    again = mod.main(SMALL + ["--table", str(table)])
    assert "table: " + str(table) in capsys.readouterr().out
    assert (out["kappa_accel"], out["hold_share"]) == (0.9, 0.5)            # the learned leader's own margins
    assert again["min_time_leader"] == {**out["min_time_leader"], "wall_s": again["min_time_leader"]["wall_s"]}
    escaped = mod.main(SMALL + ["--table", str(table), "--escape"])
    assert escaped["escape"] == "zone" and out["escape"] is None
    assert escaped["min_time_leader"]["episodes"] == 4


@pytest.mark.parametrize("extra, names", [
    (["--bearing-bins", "4"], "--bearing-bins"),
    (["--formation", "hexagon"], "--formation"),
    (["--table", "t.txt"], "--table"),
    (["--checkpoint", "hhypidrl/assets/leader_line.pt"], "--checkpoint"),
    (["--kappa-accel", "0"], "--kappa-accel"),
    (["--hold-share", "1.5"], "--hold-share"),
])
def test_recipe_bad_input_is_one_line(extra, names, capsys):
    from _recipes import load_recipe, one_error_line
    assert names in one_error_line(load_recipe("min_time_leader"), SMALL + extra, capsys)


def test_recipe_refuses_a_table_solved_for_another_problem(tmp_path, capsys):
    from _recipes import load_recipe, one_error_line
    mod = load_recipe("min_time_leader")
    table = tmp_path / "t.pt"
    mod.main(SMALL + ["--table", str(table)])
    capsys.readouterr()
    line = one_error_line(mod, SMALL + ["--table", str(table), "--dist-bins", "9"], capsys)
    assert "--table" in line and "dist_bins" in line


def test_followers_and_the_floor_run_behind_the_min_time_leader(small_line_table, tmp_path):
    from _recipes import load_recipe
    base = ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--episodes", "2",
            "--leader-table", str(small_line_table)]
    out = load_recipe("evaluate_followers").main(base + ["--controller", "ff+pd", "--no-figures", "--leader-escape"])
    assert out["leader_table"] == str(small_line_table) and out["episodes"] == 2 and out["leader_escape"] == "zone"
    assert out["config"]["feasibility"]["accel_axis_fallback"]            # the escape's limit, the table's leader
    rows = load_recipe("tracking_bound").main(["--leader", "formation-aware", "--formations", "line",
                                               "--follower-accel", "2", "--accel-leader", "--episodes", "2",
                                               "--leader-table", str(small_line_table), "--plan-iters", "0",
                                               "--authority", "1", "--iters", "50", "--leader-escape", "--horizons",
                                               "2", "--extrapolate", "3", "--out", str(tmp_path / "b")])
    assert rows[0]["leader_table"] == str(small_line_table) and rows[0]["feasibility"]["accel_axis_fallback"]
    (q,) = rows[0]["receding"]
    assert (q["horizon"], q["extrapolate"]) == (2, 3) and q["avg_pos_err"] >= rows[0]["accel_lower"] - 1e-6
    assert (tmp_path / "b" / "preview.png").stat().st_size > 0
    assert "| line | 2 | 3 |" in (tmp_path / "b" / "bound.md").read_text()


@pytest.mark.parametrize("recipe, extra, names", [
    ("evaluate_followers", ["--formation", "line", "--controller", "ff+pd", "--kappa-accel", "1"], "max_change"),
    ("tracking_bound", ["--formations", "line", "--hold-share", "0.9"], "hold_share"),
    ("evaluate_followers", ["--formation", "triangle", "--controller", "ff+pd", "--leader-checkpoint",
                            "hhypidrl/assets/leader_triangle_a3.pt"], "--leader-table"),
    ("tracking_bound", ["--formations", "line", "triangle"], "--leader-table"),
])
def test_the_table_options_refuse_what_they_cannot_drive(recipe, extra, names, small_line_table, capsys):
    from _recipes import load_recipe, one_error_line
    argv = ["--leader", "formation-aware", "--follower-accel", "2", "--episodes", "2", "--leader-table",
            str(small_line_table)] + extra
    if recipe == "tracking_bound":
        argv += ["--accel-leader"]
    assert names in one_error_line(load_recipe(recipe), argv, capsys)



def test_the_escape_benchmark_lists_the_min_time_leaders_failures_with_their_cause(small_line_table, tmp_path,
                                                                                    capsys):
    """``benchmarks/leader_escape.py --leader-table`` drives the table's leader (the same episodes as the min-time
    recipe's, so the same success rate) and gives each failure the cause the env ended it with."""
    import importlib.util
    from _recipes import load_recipe, one_error_line
    spec = importlib.util.spec_from_file_location(
        "leader_escape", Path(__file__).resolve().parents[1] / "benchmarks" / "leader_escape.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.main(["--formation", "line", "--follower-accel", "2", "--leader-table", str(small_line_table),
                  "--episodes", "4", "--steps", "20", "--json", str(tmp_path / "e.json")])
    mt = load_recipe("min_time_leader").main(SMALL + ["--table", str(small_line_table)])["min_time_leader"]
    assert out["leader"] == str(small_line_table) and out["success_rate"] == mt["success_rate"]
    causes = [row["cause"] for row in json.loads((tmp_path / "e.json").read_text())["failed"]]
    assert causes.count("left_world") == mt["failures"]["left_world"]
    assert causes.count("timed_out") == mt["failures"]["timed_out"]
    shielded = bench.main(["--formation", "line", "--follower-accel", "2", "--leader-table", str(small_line_table),
                           "--episodes", "4", "--steps", "20", "--walls", "--figure", str(tmp_path / "w.png")])
    mt = load_recipe("min_time_leader").main(SMALL + ["--table", str(small_line_table), "--walls"])["min_time_leader"]
    assert shielded["shield"]["success_rate"] == mt["success_rate"] and (tmp_path / "w.png").stat().st_size > 0
    assert shielded["shield"]["rescued"] == sum(r["shielded"]["success"] for r in shielded["failed"])
    line = one_error_line(bench, ["--formation", "line", "--follower-accel", "2", "--leader-table",
                                  str(small_line_table), "--kappa-accel", "1", "--episodes", "4"], capsys)
    assert "--leader-table" in line and "max_change" in line                # the table is for its own margins


def test_from_file_needs_an_observed_acceleration_limit(small_line_table):
    from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config
    env = load_leader_env_config(formation_aware_leader_path("line", 2.0))
    leader = MinTimeLeader.from_file(small_line_table, env.feasibility, env.robot, env.world)
    assert leader.table.value.shape[1:] == (8, 8)
    with pytest.raises(ValueError, match="acceleration limit it observes"):
        MinTimeLeader.from_file(small_line_table, env.feasibility.replace(observe=False), env.robot, env.world)
    with pytest.raises(ValueError, match="max_change"):
        MinTimeLeader.from_file(small_line_table, env.feasibility.replace(follower_max_accel=3.0), env.robot,
                                env.world)


def test_the_residual_trains_behind_the_min_time_leader_and_keeps_it_on_resume(small_line_table, tmp_path):
    from _recipes import TINY_TRAINING, load_recipe
    from hhypidrl.config import ConfigError
    run = tmp_path / "r"
    base = ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--no-progress"]
    load_recipe("sac_followers_per").main(base + ["--leader-table", str(small_line_table), "--run-dir", str(run),
                                                  "--test-episodes", "2", "--env-set", "control.residual_hold=3",
                                                  *TINY_TRAINING, "keep_buffer=true"])
    assert json.loads((run / "leader.json").read_text()) == {"table": str(small_line_table)}
    out = load_recipe("sac_followers_per").main(["--run-dir", str(run), "--resume", "--no-progress", "--test-episodes",
                                                 "2", "--set", "max_frames=96"])   # its own limit, env and table
    assert out["frames"] == 96
    saved = json.loads((run / "config.json").read_text())["env"]
    assert saved["control"]["residual_hold"] == 3 and saved["follower"]["max_accel"] == 2
    table = ["--formation", "line", "--follower-accel", "2", "--leader-table", str(small_line_table), "--episodes", "2"]
    study = load_recipe("seed_study").main(["--followers", str(run / "best.pt"), "--out", str(tmp_path / "s"), *table])
    ref = load_recipe("evaluate_followers").main(["--leader", "formation-aware", "--controller", "hm-drl",
                                                  "--followers", str(run / "best.pt"), "--paired", "--no-figures",
                                                  *table])
    assert study["leader_table"] == str(small_line_table) and study["kappa_accel"] == 0.9
    assert study["rows"][0]["hm-drl"]["avg_pos_err"] == pytest.approx(ref["avg_pos_err"], rel=1e-6)
    assert study["rows"][0]["ff+pd"]["avg_pos_err"] == pytest.approx(ref["ff_pd"]["avg_pos_err"], rel=1e-6)
    with pytest.raises(SystemExit, match="--leader-table .*max_change"):                 # solved for kappa_a = 0.9
        load_recipe("seed_study").main(["--followers", str(run / "best.pt"), "--out", str(tmp_path / "s1"),
                                        "--kappa-accel", "1", *table])
    other = tmp_path / "other.pt"
    other.write_bytes(small_line_table.read_bytes())
    with pytest.raises(ConfigError, match="a resumed run keeps its leader"):
        load_recipe("sac_followers_per").main(["--run-dir", str(run), "--resume", "--no-progress", "--leader-table",
                                               str(other)])
    with pytest.raises(ConfigError, match="--leader-table .*another problem"):
        load_recipe("sac_followers_per").main(["--leader", "formation-aware", "--formation", "line", "--follower-accel",
                                               "3", "--leader-table", str(small_line_table), "--run-dir",
                                               str(tmp_path / "r3"), *TINY_TRAINING])
    assert not (tmp_path / "r3").exists()
    with pytest.raises(ConfigError, match="--leader-table .*max_change"):              # solved for kappa_a = 0.9
        load_recipe("sac_followers_per").main(base + ["--kappa-accel", "1", "--leader-table", str(small_line_table),
                                                      "--run-dir", str(tmp_path / "rk"), *TINY_TRAINING])
    assert not (tmp_path / "rk").exists()
    with pytest.raises(ConfigError, match="--env-set feasibility.kappa_accel=0.8 contradicts --kappa-accel"):
        load_recipe("sac_followers_per").main(base + ["--kappa-accel", "1", "--env-set", "feasibility.kappa_accel=0.8",
                                                      "--run-dir", str(tmp_path / "rk"), *TINY_TRAINING])


def test_the_leader_snaps_to_the_nearest_state_in_its_table():
    grid_table = min_time_table(LINE, physical_limit(2.0, 5.4, DT), speed_steps=1, steer_steps=1, bearing_bins=8,
                                dist_bins=8, max_dist=12.0, max_iters=2)
    leader = MinTimeLeader(grid_table)
    g, n_phi = grid_table.grid, grid_table.grid.angles.numel()
    kept = torch.zeros(g.successor.shape[0], dtype=torch.bool)
    kept[grid_table.states] = True
    assert not kept.all()
    assert torch.equal(leader.snap[grid_table.states], grid_table.states)           # in the table: itself
    # full lock at top speed is out of reach from rest under the limit; it snaps to a state in the table no
    # farther (in steps of the reach) than any other
    far = (g.speeds.numel() - 1) * n_phi + (n_phi - 1)
    assert not kept[far] and kept[leader.snap[far]]
    v, phi = g.speeds.repeat_interleave(n_phi), g.angles.repeat(g.speeds.numel())
    gap = ((v - v[far]) / (ROBOT.max_accel * DT)) ** 2 + ((phi - phi[far]) / (ROBOT.max_steer_rate * DT)) ** 2
    assert float(gap[leader.snap[far]]) == pytest.approx(float(gap[kept].min()))


def test_the_margins_replace_the_leaders_own_and_need_an_acceleration_limit(tmp_path, capsys):
    from _recipes import load_recipe, one_error_line
    out = load_recipe("min_time_leader").main(SMALL + ["--kappa-accel", "1", "--hold-share", "0.75"])
    assert (out["kappa_accel"], out["hold_share"]) == (1.0, 0.75)
    line = one_error_line(load_recipe("evaluate_followers"), ["--formation", "line", "--kappa-accel", "1",
                                                              "--episodes", "2"], capsys)
    assert "--kappa-accel" in line and "--follower-accel" in line
