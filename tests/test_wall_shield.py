"""The min-time leader's wall shield: backup manoeuvres, their footprint, and a leader that keeps to them (issue 19)."""
import math

import pytest
import torch
from _recipes import SMALL_TABLE as SMALL
from tensordict import TensorDict

from hhypidrl.agents.min_time_leader import MinTimeLeader
from hhypidrl.config import ConfigError, LeaderConfig, LeaderEnvConfig, WallShieldConfig, WorldConfig
from hhypidrl.kinematics import ackermann_step
from hhypidrl.leader_relaxation import SlotLimit, move_grid
from hhypidrl.min_time import min_time_table, reachable_states
from hhypidrl.observations import leader_raw_observation, normalize_leader_observation
from hhypidrl.wall_shield import backup_clearance, backup_support, hold_reaches_target, steady_circles

LINE = torch.tensor([(-2.0, 0.0), (-4.0, 0.0), (-6.0, 0.0)], dtype=torch.float64)
FREE = SlotLimit(max_change=1e3)                 # never binds
LIMITED = SlotLimit(max_change=0.2, hold_share=1.0)   # a_f = 2 m/s^2 on the line: it binds
ROBOT, WORLD = LeaderConfig(), WorldConfig()
DT = WORLD.dt
SHIELD = WallShieldConfig(circles=2, directions=360)     # cheaper to build than the default, as safe


def _support(grid, **kw):
    return backup_support(grid, max_speed=ROBOT.max_speed, max_accel=ROBOT.max_accel,
                          max_steer_rate=ROBOT.max_steer_rate, dt=DT, **{"circle_speed": 0.4, **kw})


@pytest.fixture(scope="module")
def limited():
    grid = move_grid(LINE, LIMITED, ROBOT, DT, 3, 3)
    return grid, _support(grid, circles=3, directions=360)


def _roll_backup(grid, backups, m: int, state: int, pose, steps: int) -> torch.Tensor:
    """Positions ``[steps + 1, 2]`` of backup ``m`` from grid ``state`` at ``pose``, driven through the env's own
    kinematics by the normalised actions its moves ask for."""
    n_phi = grid.angles.numel()
    x, y, th = (torch.tensor([float(c)], dtype=torch.float64) for c in pose)
    v = grid.speeds[state // n_phi].view(1).clone()
    phi = grid.angles[state % n_phi].view(1).clone()
    out, s = [torch.cat((x, y))], state
    for _ in range(steps):
        nxt = int(grid.successor[s, int(backups.moves[m, s])])
        v1, p1 = grid.speeds[nxt // n_phi], grid.angles[nxt % n_phi]
        accel = ((v1 - v) / (ROBOT.max_accel * DT)).clamp(-1, 1)
        x, y, th, v, phi = ackermann_step(x, y, th, v, phi, accel, (p1 / ROBOT.max_steer).view(1), dt=DT,
                                          wheelbase=ROBOT.wheelbase, max_speed=ROBOT.max_speed,
                                          max_accel=ROBOT.max_accel, max_steer=ROBOT.max_steer,
                                          max_steer_rate=ROBOT.max_steer_rate)
        out.append(torch.cat((x, y)))
        s = nxt
    return torch.stack(out)


def _inside(points: torch.Tensor) -> float:
    """The smallest distance of ``points [n, 2]`` inside the world (negative: outside)."""
    x, y = points[:, 0], points[:, 1]
    return float(torch.stack((x, WORLD.width - x, y, WORLD.height - y)).min())


def test_backups_settle_into_held_circles_and_keep_to_their_own_path(limited):
    grid, backups = limited
    keep = reachable_states(grid)
    M = backups.steady.numel()
    assert backups.moves.shape == (M, grid.successor.shape[0]) and M >= 6
    assert torch.isfinite(backups.reach).any(1)[keep].float().mean() >= 0.9     # some backup from nearly everywhere
    for m, steady in enumerate(backups.steady.tolist()):
        k = int(backups.moves[m, steady])
        assert int(grid.successor[steady, k]) == steady and bool(grid.feasible[steady, k])   # it holds its circle
        assert float(grid.turn[steady, k]) != 0.0
        settled = torch.isfinite(backups.reach[:, m]).nonzero().view(-1)
        nxt = grid.successor[settled, backups.moves[m, settled]]
        assert grid.feasible[settled, backups.moves[m, settled]].all()            # every backup move is feasible
        assert torch.isfinite(backups.reach[nxt, m]).all()                        # and leads where it settles too
        assert (backups.reach[nxt, m] <= backups.reach[settled, m] + 0.25).all()  # the rest of the same path


def test_a_circle_the_limit_cannot_hold_is_not_a_backup():
    grid = move_grid(LINE, LIMITED, ROBOT, DT, 1, 1)
    n_phi = grid.angles.numel()
    for s in steady_circles(grid, torch.linspace(0.4, 3.0, 6)):
        v, phi = float(grid.speeds[s // n_phi]), float(grid.angles[s % n_phi])
        omega = v * math.tan(phi) / ROBOT.wheelbase
        assert omega ** 2 * 6.0 * DT <= 0.2 * (1 + 1e-6)          # the far slot's centripetal change fits the limit
    free = move_grid(LINE, FREE, ROBOT, DT, 1, 1)
    sharp = steady_circles(free, torch.tensor([2.0]))
    assert [round(float(free.angles[s % n_phi]), 6) for s in sharp] == [round(ROBOT.max_steer, 6),
                                                                       -round(ROBOT.max_steer, 6)]


def test_a_leader_already_circling_has_that_circle_as_its_footprint():
    grid = move_grid(LINE, FREE, ROBOT, DT, 1, 1)
    backups = _support(grid, circles=1)
    left = [m for m, s in enumerate(backups.steady.tolist())
            if float(grid.angles[s % grid.angles.numel()]) > 0][0]
    s = int(backups.steady[left])
    v, phi = float(grid.speeds[s // grid.angles.numel()]), ROBOT.max_steer
    turn = v * math.tan(phi) / ROBOT.wheelbase * DT                  # Euler: a polygon on a circle of radius rho
    rho = v * DT / (2 * math.sin(turn / 2))                          # whose centre is rho away at 90 - turn / 2 deg
    along, across = rho * math.sin(turn / 2), rho * math.cos(turn / 2)
    for x, theta, nearest in ((10.0, 0.0, 20.0 - (10.0 + across) - rho), (1.5, math.pi / 2, 1.5 - across - rho),
                              (3.0, math.pi, 3.0 - along - rho)):
        clear = backup_clearance(backups, torch.tensor(s), torch.tensor(x), torch.tensor(10.0),
                                 torch.tensor(theta), WORLD.width, WORLD.height)[left]
        assert abs(float(clear) - nearest) <= rho * math.pi / backups.directions + 1e-3, (x, theta)
    assert abs(rho - ROBOT.wheelbase / math.tan(phi)) < 1e-3                  # the closed-form turning radius
    assert v == pytest.approx(0.4)


def test_the_clearance_is_what_the_env_drives_the_backup_to(limited):
    grid, backups = limited
    keep = reachable_states(grid).nonzero().view(-1)
    gen = torch.Generator().manual_seed(0)
    states = keep[torch.randint(keep.numel(), (12,), generator=gen)]
    poses = torch.rand(12, 3, generator=gen, dtype=torch.float64) * torch.tensor([12.0, 12.0, 2 * math.pi]) + \
        torch.tensor([4.0, 4.0, -math.pi], dtype=torch.float64)
    clear = backup_clearance(backups, states, poses[:, 0].float(), poses[:, 1].float(), poses[:, 2].float(),
                             WORLD.width, WORLD.height)
    for i in range(12):
        for m in range(backups.steady.numel()):
            lap = math.ceil(2 * math.pi / abs(float(grid.turn[int(backups.steady[m]),
                                                              int(backups.moves[m, int(backups.steady[m])])]))) + 1
            path = _roll_backup(grid, backups, m, int(states[i]), poses[i].tolist(), 120 + lap)
            tol = float(backups.reach[states[i], m]) * math.pi / backups.directions + 2e-3
            assert abs(_inside(path) - float(clear[i, m])) <= tol, (i, m)


def test_a_held_move_reaches_a_target_in_the_closed_form_steps_unless_it_leaves_first():
    one = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    def reaches(x, theta, speed, turn, target, steps, margin=0.1):
        return bool(hold_reaches_target(one(x), one(10.0), one(theta), one(speed), one(turn), one(*target)[None], 0.5,
                                        WORLD.width, WORLD.height, margin, DT, steps)[0])
    # straight at 1 m/s from x = 5: within 0.5 m of x = 7 after 16 held steps (x = 6.6), not after 15
    assert reaches(5.0, 0.0, 1.0, 0.0, (7.0, 10.0), 16) and not reaches(5.0, 0.0, 1.0, 0.0, (7.0, 10.0), 15)
    assert not reaches(18.0, 0.0, 1.0, 0.0, (15.0, 10.0), 200)              # away from it, out of the world
    assert not reaches(16.0, 0.0, 1.0, 0.0, (19.5, 10.0), 200, margin=1.5)  # within the margin of the edge first
    # a held left turn of radius 1 m (0.1 rad a step at 1 m/s) from (10, 10) heading 0 passes (11, 11) after ~16 steps
    assert reaches(10.0, 0.0, 1.0, 0.1, (11.0, 11.0), 20) and not reaches(10.0, 0.0, 1.0, 0.1, (11.0, 11.0), 8)


@pytest.fixture(scope="module")
def limited_table():
    return min_time_table(LINE, LIMITED, speed_steps=3, steer_steps=3, bearing_bins=36, dist_bins=32, max_dist=16.0,
                          max_iters=80)


def _drive(leader, pose, speed, target, steps=300):
    """Drive ``leader`` in the leader env from ``pose [B, 3]`` at ``speed [B]`` (steering straight) toward ``target
    [B, 2]``; returns whether each row reached its target and whether it ever left the world."""
    from hhypidrl.envs.leader import AckermannNavEnv
    B = pose.shape[0]
    env = AckermannNavEnv(LeaderEnvConfig(), batch_size=(B,), seed=0)
    td = env.reset()
    td.set("pose", pose)
    td.set("target", target)
    td.set("speed", speed[:, None])
    reached, left = torch.zeros(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool)
    for _ in range(steps):
        raw = leader_raw_observation(td["pose"][:, 0], td["pose"][:, 1], td["pose"][:, 2], td["speed"][:, 0],
                                     td["target"])
        obs = torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), td["steer"] / ROBOT.max_steer), -1)
        td.set("action", leader(TensorDict({"observation": obs}, [B]))["action"])
        td = env.step(td)["next"]
        done = reached | left
        reached |= ~done & td["reached"][:, 0]
        p = td["pose"]
        left |= ~done & ((p[:, 0] < 0) | (p[:, 0] > WORLD.width) | (p[:, 1] < 0) | (p[:, 1] > WORLD.height))
        if (reached | left).all():
            break
    return reached, left


def test_the_shield_keeps_a_leader_that_would_drive_out_inside(limited_table):
    """Heading at the left wall 2.5 m away at 2.5 m/s with the target behind it: the table's fastest turn crosses
    the wall; the shielded leader turns inside the world and still reaches the target."""
    pose = torch.tensor([[2.5, 10.0, math.pi], [2.5, 10.0, math.pi]])
    speed, target = torch.tensor([2.5, 2.5]), torch.tensor([[8.0, 10.0], [8.0, 12.0]])
    _, left = _drive(MinTimeLeader(limited_table), pose, speed, target)
    assert left.all()
    reached, left = _drive(MinTimeLeader(limited_table, walls=SHIELD), pose, speed, target)
    assert reached.all() and not left.any()


def test_the_shield_changes_nothing_far_from_the_walls(limited_table):
    pose, speed = torch.tensor([[6.0, 10.0, 0.0]]), torch.tensor([0.0])
    leader = MinTimeLeader(limited_table)
    shielded = MinTimeLeader(limited_table, walls=SHIELD)
    raw = leader_raw_observation(pose[:, 0], pose[:, 1], pose[:, 2], speed, torch.tensor([[14.0, 10.0]]))
    obs = torch.cat((normalize_leader_observation(raw, WORLD, ROBOT), torch.zeros(1, 1)), -1)
    a = leader(TensorDict({"observation": obs}, [1]))["action"]
    b = shielded(TensorDict({"observation": obs}, [1]))["action"]
    assert torch.equal(a, b)


@pytest.mark.parametrize("field, value", [("margin", -0.1), ("circle_speed", 0.0), ("circles", 0),
                                          ("directions", 4), ("horizon", 0)])
def test_a_bad_shield_config_names_its_field(field, value):
    with pytest.raises(ConfigError, match=f"WallShieldConfig.{field}"):
        WallShieldConfig(**{field: value})


def test_the_leader_takes_only_a_shield_config(limited_table):
    with pytest.raises(TypeError, match="WallShieldConfig"):
        MinTimeLeader(limited_table, walls=0.1)



def test_the_recipes_drive_the_shielded_leader_and_record_it(small_line_table, tmp_path):
    from _recipes import load_recipe
    out = load_recipe("min_time_leader").main(SMALL + ["--table", str(small_line_table), "--walls", "0.2"])
    assert out["walls"]["margin"] == 0.2 and out["min_time_leader"]["episodes"] == 4
    base = ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--episodes", "2",
            "--leader-table", str(small_line_table), "--walls"]
    ev = load_recipe("evaluate_followers").main(base + ["--controller", "ff+pd", "--no-figures"])
    assert ev["leader_walls"] == WallShieldConfig().to_dict() and ev["episodes"] == 2
    rows = load_recipe("tracking_bound").main(["--leader", "formation-aware", "--formations", "line",
                                               "--follower-accel", "2", "--accel-leader", "--episodes", "2",
                                               "--leader-table", str(small_line_table), "--walls", "--plan-iters",
                                               "0", "--iters", "20", "--out", str(tmp_path / "b")])
    assert rows[0]["leader_walls"]["margin"] == WallShieldConfig().margin


WITHOUT_TABLE = {
    "evaluate_followers": ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2",
                           "--controller", "ff+pd"],
    "tracking_bound": ["--leader", "formation-aware", "--formations", "line", "--follower-accel", "2",
                       "--accel-leader"],
    "seed_study": ["--formation", "line", "--follower-accel", "2", "--followers",
                   "hhypidrl/assets/followers_line_fa_a2.pt", "--out", "o"],
    "sac_followers_per": ["--formation", "line", "--leader", "formation-aware", "--follower-accel", "2"],
}


@pytest.mark.parametrize("recipe, flag", [(r, f) for r in WITHOUT_TABLE for f in ("--walls", "--beam")])
def test_the_shield_or_the_beam_without_a_table_is_one_line(recipe, flag, capsys, tmp_path):
    """Only a min-time leader is shielded (``--walls``) or planned (``--beam``, :mod:`hhypidrl.min_time_plan`)."""
    from _recipes import load_recipe, one_error_line
    argv = WITHOUT_TABLE[recipe]
    if recipe == "sac_followers_per":
        argv = argv + ["--run-dir", str(tmp_path / "run")]
    line = one_error_line(load_recipe(recipe), argv + [flag], capsys)
    assert flag in line and "--leader-table" in line
    assert not (tmp_path / "run").exists()


def test_a_bad_margin_is_one_line(small_line_table, capsys):
    from _recipes import load_recipe, one_error_line
    line = one_error_line(load_recipe("min_time_leader"), SMALL + ["--table", str(small_line_table), "--walls", "-1"],
                          capsys)
    assert "--walls" in line


def test_a_residual_trains_behind_the_shielded_planned_leader_and_keeps_both_on_resume(small_line_table, tmp_path,
                                                                                         monkeypatch, capsys):
    import json
    from _recipes import TINY_TRAINING, load_recipe, one_error_line
    from hhypidrl.agents.min_time_leader import MinTimeLeader
    built = []
    real = MinTimeLeader.from_file.__func__
    monkeypatch.setattr(MinTimeLeader, "from_file",
                        classmethod(lambda cls, *a, **k: built.append(k) or real(cls, *a, **k)))
    run, mod = tmp_path / "r", load_recipe("sac_followers_per")
    mod.main(["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--no-progress",
              "--leader-table", str(small_line_table), "--walls", "0.2", "--beam", "20", "--run-dir", str(run),
              "--test-episodes", "2", *TINY_TRAINING, "keep_buffer=true"])
    assert json.loads((run / "leader.json").read_text()) == {"table": str(small_line_table), "walls": 0.2,
                                                            "beam": 20}
    assert built[-1]["walls"].margin == 0.2
    assert (built[-1]["beam"].width, built[-1]["beam"].replan) == (20, True)   # training episodes go on: replan
    resume = ["--run-dir", str(run), "--resume", "--no-progress", "--test-episodes", "2", "--set", "max_frames=96"]
    assert "--walls 0.3" in one_error_line(mod, resume + ["--walls", "0.3"], capsys)
    assert "--beam 30" in one_error_line(mod, resume + ["--beam", "30"], capsys)
    assert mod.main(resume + ["--walls", "0.2"])["frames"] == 96
    assert (built[-1]["walls"].margin, built[-1]["beam"].width) == (0.2, 20)     # kept from leader.json
    record = json.loads((run / "leader.json").read_text())
    (run / "leader.json").write_text(json.dumps(record | {"beam": 20.5}))          # a file handed over: not truncated
    assert "must be an integer" in one_error_line(mod, resume, capsys)
