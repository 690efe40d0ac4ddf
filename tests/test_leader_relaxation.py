"""The line-of-sight relaxation of the leader's minimum time under a slot acceleration limit (issue 19)."""
import itertools
import json
import math

import pytest
import torch

from hhypidrl.accel_feasibility import max_slot_velocity_change
from hhypidrl.config import FeasibilityConfig, FormationConfig, LeaderConfig, WorldConfig
from hhypidrl.leader_relaxation import (SlotLimit, design_limit, line_of_sight_progress, physical_limit,
                                        relaxed_steps)

LINE = torch.tensor([(-2.0, 0.0), (-4.0, 0.0), (-6.0, 0.0)], dtype=torch.float64)
FREE = SlotLimit(max_change=1e3)                 # never binds
ROBOT, DT = LeaderConfig(), WorldConfig().dt


def _bin(psi: torch.Tensor, value: float) -> int:
    return int((psi - value).abs().argmin())


def test_straight_ahead_without_a_binding_limit_is_the_closed_form_ramp():
    out = line_of_sight_progress(LINE, FREE, max_steps=30, speed_steps=2, steer_steps=2, heading_bins=36)
    ramp = [0.0]
    for t in range(1, 31):                       # accelerate at a_max from rest, capped at v_max; Euler steps
        ramp.append(ramp[-1] + min(ROBOT.max_accel * DT * t, ROBOT.max_speed) * DT)
    assert torch.allclose(out["H"][:, _bin(out["psi"], 0.0)], torch.tensor(ramp, dtype=torch.float64), atol=1e-9)


def test_symmetric_in_the_heading_and_a_tighter_limit_never_goes_further():
    kw = dict(max_steps=30, speed_steps=2, steer_steps=2, heading_bins=72)
    free = line_of_sight_progress(LINE, FREE, **kw)
    tight = line_of_sight_progress(LINE, physical_limit(2.0, 5.4, DT), **kw)
    H = tight["H"]
    assert torch.allclose(H[:, 1:], H[:, 1:].flip(-1), atol=1e-9)     # psi and -psi (bin 0 is -pi itself)
    assert (tight["H"] <= free["H"] + 1e-9).all()
    side = _bin(tight["psi"], math.pi / 2)
    assert tight["H"][-1, side] < free["H"][-1, side] - 0.5          # the limit slows the turn by metres
    assert 0 < tight["feasible_share"] < free["feasible_share"] <= 1


def test_the_recursion_is_the_best_move_sequence_by_brute_force():
    """Three steps from rest on the coarsest move grid: every one of the 9^3 sequences simulated with the env's Euler
    step, infeasible ones dropped; the best displacement along the line of sight is H[3]."""
    limit = physical_limit(2.0, 5.4, DT)
    out = line_of_sight_progress(LINE, limit, max_steps=3, speed_steps=1, steer_steps=1, heading_bins=1440)
    dv, dp = ROBOT.max_accel * DT, ROBOT.max_steer_rate * DT
    moves = list(itertools.product((-1, 0, 1), (-1, 0, 1)))
    for k in (_bin(out["psi"], 0.0), _bin(out["psi"], 0.7), _bin(out["psi"], 2.0)):
        psi0, best = out["psi"][k].item(), -math.inf
        for seq in itertools.product(moves, repeat=3):
            v = phi = 0.0
            psi, x, ok = psi0, 0.0, True
            for kv, kp in seq:
                v1, p1 = v + kv * dv, phi + kp * dp
                if not (-1e-12 <= v1 <= ROBOT.max_speed and abs(p1) <= ROBOT.max_steer + 1e-12):
                    ok = False
                    break
                now, nxt = torch.tensor([v, phi], dtype=torch.float64), torch.tensor([v1, p1], dtype=torch.float64)
                change = max_slot_velocity_change(now[0], now[1], nxt[0], nxt[1], LINE, wheelbase=ROBOT.wheelbase,
                                                  dt=DT)
                if change > limit.max_change + 1e-12:
                    ok = False
                    break
                x += v1 * math.cos(psi) * DT                              # the old heading, the new speed
                psi += v1 * math.tan(p1) / ROBOT.wheelbase * DT
                v, phi = v1, p1
            if ok:
                best = max(best, x)
        assert out["H"][3, k].item() == pytest.approx(best, abs=1e-5)


def test_relaxed_steps_is_the_first_step_past_the_distance_left():
    H = torch.tensor([[0.0, 0.0], [0.5, 1.0], [1.0, 2.0]], dtype=torch.float64)   # bins: psi = -pi, 0
    psi0 = torch.tensor([0.0, 0.1, math.pi - 0.01, -math.pi, 0.0])
    dist0 = torch.tensor([1.4, 2.0, 1.4, 1.0, 9.0])
    steps = relaxed_steps(H, psi0, dist0, target_radius=0.5)
    assert steps.tolist()[:4] == [1.0, 2.0, 2.0, 2.0] and math.isinf(steps[4])


def test_design_limit_takes_the_configs_margins():
    f = FeasibilityConfig(enabled=True, formation=FormationConfig(name="line"), follower_max_accel=2.0)
    lim = design_limit(f, DT)
    assert lim.max_change == pytest.approx(0.9 * 2.0 * DT) and lim.hold_share == 0.5
    assert lim.max_slot_speed == pytest.approx(0.9 * 5.4)
    assert physical_limit(2.0, 5.4, DT) == SlotLimit(0.2, None, 5.4)


def test_recipe_runs_and_pairs_the_leader_with_both_relaxations(tmp_path, capsys):
    from _recipes import load_recipe
    mod = load_recipe("leader_relaxation")
    out = tmp_path / "r.json"
    summary = mod.main(["--formation", "line", "--follower-accel", "2", "--episodes", "3", "--speed-steps", "1",
                        "--steer-steps", "1", "--heading-bins", "36", "--max-steps", "200", "--json", str(out),
                        "--figure", str(tmp_path / "r.png")])
    saved = json.loads(out.read_text())
    assert saved["checkpoint"].endswith("leader_line_a2.pt") and saved["episodes"] == 3
    assert set(saved["relaxations"]) == {"physical", "design"}
    assert saved["relaxations"]["design"]["limit"]["hold_share"] == 0.5
    assert saved["relaxations"]["physical"]["limit"]["max_change"] == pytest.approx(0.2)
    phys = saved["relaxations"]["physical"]
    assert phys["beyond_horizon"] < 3 and 20 < phys["steps_mean"] < 200     # the coarsest grid cannot steer at speed
    assert (tmp_path / "r.png").stat().st_size > 0 and summary["formation"] == "line"


@pytest.mark.parametrize("argv, names", [
    (["--formation", "hexagon", "--follower-accel", "2"], "--formation"),
    (["--formation", "line", "--follower-accel", "0"], "--follower-accel"),
    (["--formation", "line", "--follower-accel", "2", "--checkpoint", "hhypidrl/assets/leader_line.pt"],
     "--checkpoint"),
    (["--formation", "triangle", "--follower-accel", "3", "--checkpoint", "hhypidrl/assets/leader_line_a3.pt"],
     "--checkpoint"),
])
def test_recipe_bad_input_is_one_line(argv, names, capsys):
    from _recipes import load_recipe, one_error_line
    assert names in one_error_line(load_recipe("leader_relaxation"), argv, capsys)
