"""Named feedback gains (``control.GAINS``, docs/gains.md): the deadbeat law against closed forms and the floor."""
import pytest
import torch
from _recipes import load_recipe, one_error_line

from hhypidrl.agents.followers import gains_tag
from hhypidrl.config import ControlConfig
from hhypidrl.control import GAINS, deadbeat_gains, pd_closed_loop_matrix


def test_deadbeat_gains_close_any_error_in_one_step():
    """``e_{t+1} = (1 - dt K_p) e_t - dt K_d d_t`` (SPEC §3's PD on a velocity-commanded point): with ``K_p = 1/dt,
    K_d = 0`` the error row of the closed loop is zero, so any error inside the speed limit is gone after one step;
    the paper's gains do not."""
    for dt in (0.1, 0.05, 0.02):
        kp, kd = deadbeat_gains(dt)
        assert (kp, kd) == (pytest.approx(1 / dt), 0.0)
        a = pd_closed_loop_matrix(kp, kd, dt)
        state = torch.tensor([0.7, -0.3, 2.0], dtype=torch.float64)
        assert (a @ state)[0] == pytest.approx(0.0, abs=1e-12)
    paper = pd_closed_loop_matrix(*GAINS["paper"](0.1), 0.1)
    # 1 - dt K_p - K_d (1 - b) with b = filter_tau / (filter_tau + dt) = 0.5: the derivative term overshoots
    assert paper[0, 0] == pytest.approx(1 - 0.5 - 1.5 * 0.5)
    # its characteristic polynomial, by hand from the matrix: z (z^2 - 0.25 z - 0.5) for these gains, so the slow
    # mode keeps (0.25 + sqrt(0.0625 + 2)) / 2 = 0.843 of the error per step and the other flips its sign
    eig = sorted(torch.linalg.eigvals(paper).real.tolist())
    slow, fast = (0.25 + (0.0625 + 2) ** 0.5) / 2, (0.25 - (0.0625 + 2) ** 0.5) / 2
    assert eig == pytest.approx([fast, 0.0, slow], abs=1e-9)
    assert GAINS["paper"](0.1) == (ControlConfig().kp, ControlConfig().kd)


def test_gains_tag_names_the_file_of_a_residual():
    from hhypidrl.control import gain_fields, gains_name
    assert gain_fields("paper", 0.1) == {"kp": 5.0, "kd": 1.5} and gains_name(10.0, 0.0, 0.1) == "deadbeat"
    assert gains_name(7.0, 0.0, 0.1) is None
    assert gains_tag(ControlConfig(), 0.1) == ""
    assert gains_tag(ControlConfig(kp=10.0, kd=0.0), 0.1) == "_deadbeat"
    assert gains_tag(ControlConfig(kp=10.0, kd=0.0), 0.05) == "_kp10_kd0"
    assert gains_tag(ControlConfig(kp=7.5, kd=0.5), 0.1) == "_kp7.5_kd0.5"


def test_deadbeat_lands_on_the_slot_after_the_spawn_transient():
    """Behind the formation-aware leader (its slots stay within the followers' speed limit) the intent feed-forward is
    exact, so a follower on deadbeat gains is on its slot from the first step its command is not saturated on: every
    step after the spawn transient has zero error (float32); the paper's gains still carry it."""
    from hhypidrl.agents.leader import leader_feasibility, make_leader_policy
    from hhypidrl.tracking_floor import floor_config, floor_episodes
    leader = make_leader_policy("formation-aware", formation="triangle")
    feas = leader_feasibility("formation-aware", formation="triangle")
    errs = {}
    for name in ("deadbeat", "paper"):
        kp, kd = GAINS[name](0.1)
        ep = floor_episodes(floor_config("triangle", feas, ff_source="intent", kp=kp, kd=kd), 6, 2, leader)
        errs[name] = ep["pos_err"][:, 3:][ep["valid"][:, 3:]]          # 1 m of spawn offset, 0.54 m per step
    assert errs["deadbeat"].max() < 1e-4
    assert errs["paper"].mean() > 1e-3


def test_deadbeat_ff_p_reaches_the_certified_floor():
    """The certified floor of any controller limited to v_f,max (``tracking_bound.py``, float64, an independent
    primal-dual solve) is what deadbeat FF + P measures on the same episodes behind the formation-aware leader, to
    float32 rounding of positions ~20 m from the origin (1e-5 m); the paper's gains are far above it."""
    tb, ef = load_recipe("tracking_bound"), load_recipe("evaluate_followers")
    common = ["--leader", "formation-aware", "--episodes", "4", "--seed", "3"]
    (row,) = tb.main(common + ["--formations", "triangle", "--iters", "300", "--authority", "1", "--plan-iters", "0",
                               "--ff-source", "intent"])
    law = ef.main(common + ["--formation", "triangle", "--controller", "ff+pd", "--gains", "deadbeat", "--no-figures"])
    assert row["lower"] - 1e-5 <= law["avg_pos_err"] <= row["lower"] + 1e-5
    assert row["ff_pd"] > 10 * row["lower"]
    assert law["config"]["control"]["kp"] == 10.0 and law["config"]["control"]["kd"] == 0.0


def test_a_residual_keeps_the_gains_it_was_trained_on(capsys):
    """A residual only means what it was trained on top of: asking it for other gains is one clear line."""
    ef = load_recipe("evaluate_followers")
    from hhypidrl.agents.followers import shipped_followers_path
    path = shipped_followers_path("triangle", "formation-aware")
    line = one_error_line(ef, ["--controller", "hm-drl", "--leader", "formation-aware", "--followers", str(path),
                               "--gains", "deadbeat", "--episodes", "2", "--no-figures"], capsys)
    assert "--gains deadbeat asks for K_p = 10, K_d = 0" in line and "trained on K_p = 5, K_d = 1.5" in line
    line = one_error_line(ef, ["--controller", "ff+pd", "--gains", "deadbeat", "--kd", "0"], capsys)
    assert "--kd" in line and "--gains deadbeat" in line


def test_gains_study_picks_deadbeat_on_validation_episodes_and_writes_its_report(tmp_path):
    """The recipe's grid (validation seed) puts K_p = 1/dt, K_d = 0 lowest nominally, and its test cell measures
    deadbeat at the floor, paired, with both figures written."""
    gs = load_recipe("gains_study")
    s = gs.main(["--formations", "triangle", "--cells", "formation-aware:nominal", "--kp", "5", "10", "--kd", "0",
                 "1.5", "--episodes", "3", "--floor-iters", "300", "--no-progress", "--out", str(tmp_path)])
    nominal = next(b for b in s["best_on_grid"] if b["condition"] == "nominal")
    assert (nominal["kp"], nominal["kd"]) == (10.0, 0.0)
    assert len(s["grid"]) == 2 * 2 * 2 and s["grid_seed"] != s["seed"]
    (cell,) = s["cells"]
    gap, half = cell["floor"]["deadbeat P above the floor"]
    assert abs(gap) < 1e-5 and cell["paired"]["deadbeat P - paper PD"]["avg_pos_err"][0] < -0.01
    assert {p.name for p in tmp_path.iterdir()} >= {"gains.json", "gains.md", "gains_grid.png", "gains_test.png"}
