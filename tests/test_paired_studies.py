"""recipes/seed_study.py and recipes/compare_hierarchies.py: controllers paired on the same test episodes."""
from pathlib import Path

import pytest
from _recipes import TINY_TRAINING, load_recipe as _recipe

ASSETS = Path(__file__).resolve().parents[1] / "hhypidrl" / "assets"


def test_rows_match_evaluate_followers_and_the_mean_over_identical_seeds_is_exact(tmp_path):
    ckpt = ASSETS / "followers_line_fa.pt"
    twin = tmp_path / "same_seed_again.pt"           # the same file twice would be refused: a copy stands for it
    twin.write_bytes(ckpt.read_bytes())
    out = _recipe("seed_study").main(["--followers", str(ckpt), str(twin), "--formation", "line",
                                      "--disturbance", "disturbed", "--episodes", "6", "--out", str(tmp_path)])
    ref = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", "line", "--controller",
                                              "hm-drl", "--followers", str(ckpt), "--disturbance", "disturbed",
                                              "--episodes", "6", "--paired", "--no-figures"])
    row = out["rows"][0]
    assert row["ff_source"] == "intent" and row["residual_hold"] == 3
    assert row["hm-drl"]["avg_pos_err"] == pytest.approx(ref["avg_pos_err"], rel=1e-6)
    assert row["ff+pd"]["avg_pos_err"] == pytest.approx(ref["ff_pd"]["avg_pos_err"], rel=1e-6)
    assert row["paired"]["avg_pos_err"][0] == pytest.approx(ref["paired_vs_ff_pd"]["avg_pos_err"][0], abs=1e-7)
    mean, half = out["over_seeds"]["avg_pos_err"]
    assert mean == pytest.approx(row["hm-drl"]["avg_pos_err"]) and half == pytest.approx(0.0, abs=1e-12)
    assert (tmp_path / "seeds.json").exists() and "Over the 2 checkpoints" in (tmp_path / "seeds.md").read_text()


def test_follower_accel_rows_match_evaluate_followers_and_a_residual_is_kept_to_its_limit(tmp_path):
    """``--follower-accel 3``: the limited followers, the leader shipped for the limit, each residual's own
    square-root law; the row equals evaluate_followers' on the same episodes, and a residual is refused under
    another limit than the one it was trained for."""
    ckpt = ASSETS / "followers_triangle_fa_a3.pt"
    out = _recipe("seed_study").main(["--followers", str(ckpt), "--formation", "triangle", "--follower-accel", "3",
                                      "--episodes", "4", "--out", str(tmp_path)])
    ref = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", "triangle",
                                              "--follower-accel", "3", "--controller", "hm-drl", "--episodes", "4",
                                              "--paired", "--no-figures"])
    row = out["rows"][0]
    assert out["follower_accel"] == 3.0 and row["hm-drl"]["accel_p95"] <= 3.0 + 1e-4
    assert row["hm-drl"]["avg_pos_err"] == pytest.approx(ref["avg_pos_err"], rel=1e-6)
    assert row["ff+pd"]["avg_pos_err"] == pytest.approx(ref["ff_pd"]["avg_pos_err"], rel=1e-6)
    assert "a_f = 3 m/s²" in (tmp_path / "seeds.md").read_text()
    with pytest.raises(SystemExit, match="was trained for followers limited to 3 m/s\\^2, and no --follower-accel"):
        _recipe("seed_study").main(["--followers", str(ckpt), "--formation", "triangle", "--episodes", "2",
                                    "--out", str(tmp_path / "o")])



def test_the_line_residual_for_a_f_2_is_picked_behind_the_leader_trained_for_2():
    """``--follower-accel 2 --formation line``: the residual trained behind ``leader_line_a2.pt`` under that limit, on
    the square-root law with the intent feed-forward, not the one trained for 3."""
    from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
    path = shipped_followers_path("line", "formation-aware", follower_accel=2.0)
    assert path.name == "followers_line_fa_a2.pt"
    cfg = load_follower_policy(path).env_config
    assert cfg["follower"]["max_accel"] == 2.0 and cfg["feasibility"]["follower_max_accel"] == 2.0
    assert cfg["control"]["feedback"] == "sqrt" and cfg["control"]["ff_source"] == "intent"
    args = ["--leader", "formation-aware", "--formation", "line", "--follower-accel", "2", "--controller", "hm-drl",
            "--episodes", "3", "--no-figures"]
    picked = _recipe("evaluate_followers").main(args)
    direct = _recipe("evaluate_followers").main(args + ["--followers", str(path)])
    other = _recipe("evaluate_followers").main(args + ["--followers", str(ASSETS / "followers_line_fa_a3.pt")])
    assert picked["avg_pos_err"] == direct["avg_pos_err"] != other["avg_pos_err"]
    assert picked["accel_p95"] <= 2.0 + 1e-4

@pytest.mark.parametrize("formation", ["triangle", "line"])
def test_the_shipped_a_f_2_preview_residuals_carry_the_law_they_were_trained_on(formation):
    """``followers_F_fa_a2_preview.pt`` (issue 19): trained at ``a_f = 2`` behind the min-time leader of
    ``kappa_a = eta = 1`` on the 6-step preview law with the square-root feedback, a third of the authority; the
    env config they carry is what every loader applies."""
    from hhypidrl.agents.followers import load_follower_policy
    cfg = load_follower_policy(ASSETS / f"followers_{formation}_fa_a2_preview.pt").env_config
    assert cfg["formation"]["name"] == formation and cfg["follower"]["max_accel"] == 2.0
    assert {k: cfg["control"][k] for k in ("preview_horizon", "a_scaling", "feedback", "ff_source", "residual_hold")} \
        == {"preview_horizon": 6, "a_scaling": 0.1, "feedback": "sqrt", "ff_source": "intent", "residual_hold": 3}
    assert (cfg["feasibility"]["kappa_accel"], cfg["feasibility"]["accel_hold_share"]) == (1.0, 1.0)


def test_a_residual_trained_under_a_limit_needs_one_and_under_another_is_evaluated_with_a_note(capsys):
    """evaluate_followers: without ``--follower-accel`` a residual trained for ``a_f = 2`` is one line naming the flag
    to give; under another limit it runs (a robustness test), says so, and its followers keep to that limit."""
    from _recipes import one_error_line
    args = ["--leader", "formation-aware", "--formation", "line", "--controller", "hm-drl", "--followers",
            str(ASSETS / "followers_line_fa_a2_preview.pt"), "--episodes", "2", "--no-figures"]
    line = one_error_line(_recipe("evaluate_followers"), args, capsys)
    assert "limited to 2 m/s^2" in line and "give --follower-accel 2" in line
    out = _recipe("evaluate_followers").main(args + ["--follower-accel", "3"])
    assert "a condition it was not trained in" in capsys.readouterr().out
    assert out["config"]["control"]["preview_horizon"] == 6 and out["follower_accel"] == 3.0
    assert 2.0 + 1e-3 < out["accel_max"] <= 3.0 + 1e-4


def test_missing_checkpoint_is_one_clear_line(tmp_path):
    with pytest.raises(SystemExit, match="--followers: .*nope.pt does not exist"):
        _recipe("seed_study").main(["--followers", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "o")])


def test_compare_hierarchies_pairs_the_same_episodes(tmp_path):
    out = _recipe("compare_hierarchies").main(["--formations", "line", "--conditions", "nominal", "--episodes", "5",
                                               "--out", str(tmp_path)])
    cell = out["cells"][0]
    fa, paper = cell["formation-aware"], cell["paper"]
    assert fa["ff_source"] == "intent" and paper["ff_source"] == "backward"
    assert paper["residual"].endswith("followers_triangle.pt") and fa["residual"].endswith("followers_line_fa.pt")
    d = cell["paired"]["hm-drl: formation-aware - paper"]["avg_pos_err"][0]
    assert d == pytest.approx(fa["hm-drl"]["avg_pos_err"] - paper["hm-drl"]["avg_pos_err"], abs=1e-6)
    d = cell["paired"]["formation-aware: hm-drl - ff+pd"]["avg_pos_err"][0]
    assert d == pytest.approx(fa["hm-drl"]["avg_pos_err"] - fa["ff+pd"]["avg_pos_err"], abs=1e-6)
    assert "line, nominal" in (tmp_path / "hierarchies.md").read_text()


@pytest.mark.parametrize("arg, message", [("line", "expected FORMATION:PATH"), ("line:/nope.pt", "does not exist")])
def test_compare_hierarchies_bad_residual_argument(arg, message, capsys):
    with pytest.raises(SystemExit):
        _recipe("compare_hierarchies").main(["--disturbed-residual", arg])
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("formation", ["triangle", "line"])
def test_disturbed_residual_is_shipped_and_picked_under_the_disturbed_preset(formation):
    from hhypidrl.agents.followers import load_follower_policy, shipped_followers_path
    from hhypidrl.config import disturbance_preset
    path = shipped_followers_path(formation, "formation-aware", "disturbed")
    assert path.name == f"followers_{formation}_fa_disturbed.pt"
    trained = load_follower_policy(path).env_config
    assert trained["disturbance"] == disturbance_preset("disturbed").to_dict()
    assert trained["control"]["ff_source"] == "intent" and trained["feasibility"]["enabled"]
    args = ["--leader", "formation-aware", "--formation", formation, "--controller", "hm-drl", "--episodes", "4",
            "--no-figures"]
    picked = _recipe("evaluate_followers").main(args + ["--disturbance", "disturbed"])
    direct = _recipe("evaluate_followers").main(args + ["--disturbance", "disturbed", "--followers", str(path)])
    nominal_residual = _recipe("evaluate_followers").main(
        args + ["--disturbance", "disturbed", "--followers", str(shipped_followers_path(formation, "formation-aware"))])
    assert picked["avg_pos_err"] == direct["avg_pos_err"] != nominal_residual["avg_pos_err"]


def test_compare_hierarchies_acceleration_condition_pairs_three_hierarchies_and_a_floor(tmp_path):
    out = _recipe("compare_hierarchies").main(["--formations", "triangle", "--conditions-only", "--follower-accel",
                                               "3", "--episodes", "3", "--out", str(tmp_path)])
    cell = out["cells"][0]
    assert cell["condition"] == "a_f=3" and cell["follower_accel"] == 3.0
    acc, fa = cell["accel-aware"], cell["formation-aware"]
    assert acc["feedback"] == "sqrt" and fa["feedback"] == "pd"
    assert acc["residual"].endswith("followers_triangle_fa_a3.pt")
    d = cell["paired"]["hm-drl: accel-aware - formation-aware"]["avg_pos_err"][0]
    assert d == pytest.approx(acc["hm-drl"]["avg_pos_err"] - fa["hm-drl"]["avg_pos_err"], abs=1e-6)
    floor = cell["floor"]
    assert 0 < floor["lower"] <= floor["upper"] + 1e-9
    assert floor["lower"] <= acc["ff+pd"]["avg_pos_err"] + 1e-6            # no controller beats the floor
    for h in ("paper", "formation-aware", "accel-aware"):
        assert cell[h]["ff+pd"]["accel_max"] <= 3.0 + 1e-4 and cell[h]["hm-drl"]["accel_p95"] <= 3.0 + 1e-4
    assert "triangle, 3" in (tmp_path / "hierarchies.md").read_text()


def test_accel_sweep_figures_draw_every_hierarchy(tmp_path):
    import torch
    from hhypidrl.plotting.formation import animate_formations, fig_formations_side_by_side
    from hhypidrl.plotting.hierarchy import fig_accel_sweep
    rows = [{"formation": "line", "hierarchy": h, "controller": c, "follower_accel": a, "avg_pos_err": 0.1 + k}
            for k, h in enumerate(("paper", "formation-aware", "accel-aware")) for c in ("ff+pd", "hm-drl")
            for a in (None, 3.0)] + [{"formation": "line", "hierarchy": "accel-aware", "controller": "floor",
                                      "follower_accel": 3.0, "avg_pos_err": 0.05}]
    assert fig_accel_sweep(rows, tmp_path / "s.png", ["line"]).stat().st_size > 0
    t = torch.linspace(0, 1, 6)
    traj = {"leader_pose": torch.stack((5 + t, 5 + t, t), -1), "positions": torch.stack((4 + t, 4 + t), -1)[:, None],
            "desired": torch.stack((4 + t, 4.2 + t), -1)[:, None], "target": torch.tensor([9.0, 9.0])}
    short = {k: (v[:3] if k != "target" else v) for k, v in traj.items()}
    assert fig_formations_side_by_side({"a": traj, "b": short}, tmp_path / "t.png").stat().st_size > 0
    assert animate_formations({"a": traj, "b": short}, tmp_path / "t.gif").stat().st_size > 0


def test_a_residual_trained_behind_a_leader_file_planning_for_another_limit_is_tested_behind_it(tmp_path):
    """``--leader-checkpoint`` (the a_f = 3 leader) with ``--follower-accel 2``: the residual trains behind that file
    planning for 2 (kept in ``leader.json``), seed_study tests it behind the same leader and limit as
    evaluate_followers does, and a resumed run refuses another leader file."""
    leader, run = ASSETS / "leader_triangle_a3.pt", tmp_path / "r"
    _recipe("sac_followers_per").main(["--leader", "formation-aware", "--leader-checkpoint", str(leader),
                                       "--follower-accel", "2", "--run-dir", str(run), "--no-progress",
                                       "--test-episodes", "2", *TINY_TRAINING])
    import json
    assert json.loads((run / "leader.json").read_text()) == {"checkpoint": str(leader)}
    env = json.loads((run / "config.json").read_text())["env"]
    assert env["feasibility"]["follower_max_accel"] == 2 and env["follower"]["max_accel"] == 2
    out = _recipe("seed_study").main(["--followers", str(run / "best.pt"), "--formation", "triangle",
                                      "--leader-checkpoint", str(leader), "--follower-accel", "2", "--episodes", "3",
                                      "--out", str(tmp_path / "s")])
    ref = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--leader-checkpoint", str(leader),
                                              "--formation", "triangle", "--follower-accel", "2", "--controller",
                                              "hm-drl", "--followers", str(run / "best.pt"), "--episodes", "3",
                                              "--paired", "--no-figures"])
    row = out["rows"][0]
    assert out["leader_checkpoint"] == str(leader) and row["hm-drl"]["accel_p95"] <= 2.0 + 1e-4
    assert row["hm-drl"]["avg_pos_err"] == pytest.approx(ref["avg_pos_err"], rel=1e-6)
    assert row["ff+pd"]["avg_pos_err"] == pytest.approx(ref["ff_pd"]["avg_pos_err"], rel=1e-6)
    from hhypidrl.config import ConfigError
    with pytest.raises(ConfigError, match="a resumed run keeps its leader"):
        _recipe("sac_followers_per").main(["--run-dir", str(run), "--resume", "--no-progress", "--leader-checkpoint",
                                           str(ASSETS / "leader_line_a3.pt")])
