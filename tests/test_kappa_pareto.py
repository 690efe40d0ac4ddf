"""recipes/kappa_pareto.py: the leader's time against the formation's error over κ (issue 12)."""
import json
import shutil
from pathlib import Path

import pytest
from _recipes import load_recipe as _recipe

from hhypidrl import cli
from hhypidrl.agents.followers import shipped_followers_path
from hhypidrl.agents.leader import ASSETS, load_leader_policy
from hhypidrl.config import ControlConfig, FeasibilityConfig, FormationConfig, FormationEnvConfig
from hhypidrl.envs import make_formation_env
from hhypidrl.follower_eval import evaluate

EPISODES = 3



@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One small run: triangle, two κ, the shipped formation-aware leader and a copy of it given as --trained."""
    root = tmp_path_factory.mktemp("pareto")
    trained = root / "best.pt"
    shutil.copy(ASSETS / "leader_triangle.pt", trained)
    out = root / "out"
    result = _recipe("kappa_pareto").main(["--formations", "triangle", "--kappas", "0.7", "1.0", "--episodes",
                                           str(EPISODES), "--floor-iters", "300", "--no-progress", "--out", str(out),
                                           "--trained", f"triangle:0.9:{trained}"])
    return result, out


def test_writes_every_point_with_its_numbers(run):
    result, out = run
    assert (out / "pareto.png").stat().st_size > 10_000
    on_disk = json.loads((out / "pareto.json").read_text())
    assert {"command", "episodes", "seed", "kappas", "formations", "floor_iters", "wall_s", "points",
            "references"} <= set(on_disk) and len(on_disk["points"]) == 5
    points = result["points"]
    assert [(p["family"], p["kappa"]) for p in points] == [
        ("paper leader + limit", 0.7), ("paper leader + limit", 1.0), ("formation-aware", 0.9),
        ("formation-aware", 0.9), ("shipped pair", None)]
    for p in points:
        assert p["formation"] == "triangle" and p["episodes"] == EPISODES and p["seed"] == 0 and p["wall_s"] > 0
        assert 0 <= p["leader_success_rate"] <= 1 and p["leader_mean_steps"] > 0
        assert {"avg_pos_err", "avg_dist_err", "success_rate"} <= set(p["ff_pd"]) <= set(p["hm_drl"])
        assert p["floor"]["iters"] == 300
    # the paper leader runs under the triangle's limit at each κ; the formation-aware ones under their stored limit
    assert [p["feasibility"]["enabled"] for p in points] == [True] * 4 + [False]
    assert points[0]["feasibility"]["formation"]["name"] == "triangle"
    assert points[0]["feasibility"]["gives_way"] == "speed"
    assert [p["ff_pd"]["ff_source"] for p in points] == ["intent"] * 4 + ["backward"]
    # the fa residual with the fields it was trained with; the shipped pair with the paper leader's residual
    assert points[2]["hm_drl"]["ff_source"] == "intent" and points[2]["hm_drl"]["residual_hold"] == 3
    assert Path(points[4]["hm_drl"]["checkpoint"]).name == "followers_triangle.pt"
    assert points[2]["ff_pd"] == points[3]["ff_pd"]                  # the copy is the same leader
    (ref,) = result["references"]
    assert (ref["formation"], ref["leader_mean_steps"], ref["avg_pos_err"]) == ("triangle", 48.1, 0.191)
    assert (out / "pareto.md").read_text().count("| triangle |") == 6


def test_ff_pd_point_is_evaluate_on_the_same_config(run):
    """The κ = 0.7 point's FF + PD, rebuilt by hand: paper leader, the triangle's limit, intent feed-forward."""
    point = run[0]["points"][0]
    cfg = FormationEnvConfig(formation=FormationConfig(name="triangle"), control=ControlConfig(
        ff_source="intent", use_rl=False), feasibility=FeasibilityConfig(
        enabled=True, kappa=0.7, formation=FormationConfig(name="triangle")))
    s, _ = evaluate(lambda b: make_formation_env(cfg, num_envs=b, leader_policy=load_leader_policy()), EPISODES,
                    seed=0)
    assert (point["ff_pd"]["avg_pos_err"], point["ff_pd"]["avg_dist_err"]) == (s["avg_pos_err"], s["avg_dist_err"])
    # every leader arrived and nobody collided: the leader's mean steps are the controller's episode lengths
    assert point["leader_success_rate"] == 1.0 and s["collided_rate"] == 0.0
    assert point["leader_mean_steps"] == pytest.approx(s["steps"])


def test_hm_drl_point_is_evaluate_followers_formation_aware(run):
    ref = _recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", "triangle", "--controller",
                                              "hm-drl", "--episodes", str(EPISODES), "--seed", "0", "--no-figures"])
    hm = run[0]["points"][2]["hm_drl"]
    assert (hm["avg_pos_err"], hm["avg_dist_err"], hm["success_rate"]) == (
        ref["avg_pos_err"], ref["avg_dist_err"], ref["success_rate"])


def test_floor_is_below_every_controller(run):
    for p in run[0]["points"]:
        f = p["floor"]
        assert 0 < f["lower"] <= f["upper"] + 1e-9
        assert f["lower"] <= p["ff_pd"]["avg_pos_err"] and f["lower"] <= p["hm_drl"]["avg_pos_err"]


def test_no_floor_skips_it(tmp_path):
    result = _recipe("kappa_pareto").main(["--formations", "line", "--kappas", "1", "--episodes", "2", "--no-floor",
                                           "--no-progress", "--out", str(tmp_path)])
    assert result["floor_iters"] is None and all(p["floor"] is None for p in result["points"])
    shipped_pair = result["points"][-1]
    assert shipped_pair["hm_drl"] is None and result["references"] == []      # the paper gives no line number
    assert (tmp_path / "pareto.png").exists()


BAD = [
    ("--kappas 0", "--kappas: must be a finite number in (0.0, 1.0], got 0"),
    ("--kappas 0.8 1.5", "--kappas: must be a finite number in (0.0, 1.0], got 1.5"),
    ("--trained triangle:0.7", "--trained: must be FORMATION:KAPPA:PATH"),
    ("--trained triangle:fast:{leader}", "KAPPA must be a number in (0.0, 1.0], got 'fast'"),
    ("--trained triangle:0.7:{missing}", "no such checkpoint file"),
    ("--trained triangle:0.7:{leader}", "the checkpoint was trained with formation 'triangle' at κ = 0.9"),
    ("--trained line:0.9:{leader}", "the checkpoint was trained with formation 'triangle' at κ = 0.9"),
    ("--trained triangle:0.9:{paper}", "the checkpoint was trained with no limit"),
    ("--trained triangle:0.9:{followers}", "is a follower policy checkpoint, expected a leader policy"),
    ("--formations triangle --trained line:0.9:{leader}", "formation 'line' is not among --formations (triangle)"),
    ("--formations square", "no formation-aware residual is shipped for formation 'square' (shipped for: line, "
                            "triangle)"),
    ("--episodes 0", "--episodes: must be in [1, 1000000], got 0"),
]


@pytest.mark.parametrize("argv, needle", BAD, ids=[a for a, _ in BAD])
def test_bad_input_gives_one_clear_line(argv, needle, tmp_path, capsys):
    files = {"leader": ASSETS / "leader_triangle.pt", "paper": ASSETS / "leader.pt", "missing": tmp_path / "no.pt",
             "followers": shipped_followers_path("triangle")}
    with pytest.raises(SystemExit) as exit_info:
        cli.run(_recipe("kappa_pareto").main, argv.format(**files).split() + ["--out", str(tmp_path / "out")])
    code, err = exit_info.value.code, capsys.readouterr().err
    text = code if isinstance(code, str) else err
    lines = [line for line in text.splitlines() if "error" in line]
    assert code != 0 and "Traceback" not in text + err
    assert len(lines) == 1 and needle in lines[0], text
    assert not (tmp_path / "out").exists()                          # refused before anything ran
