"""The margins' trade-off recipe: a leader's steps against its followers' AvgPosErr, from three recipes' JSONs."""
import json

import pytest


def _files(tmp_path, tag: str, steps: float, hm: float, formation: str = "triangle", table: str = "t.pt",
           followers_table: str = "t.pt") -> list:
    leader = {"formation": formation, "follower_accel": 2.0, "kappa_accel": 1.0, "hold_share": 0.5,
              "table": {"file": table}, "min_time_leader": {"avg_steps": steps, "avg_steps_ci": 1.5,
                                                            "success_rate": 0.999}}
    followers = {"formation": "triangle", "leader_table": followers_table, "success_rate": 1.0, "avg_pos_err": hm,
                 "avg_pos_err_ci95": 0.004, "ff_pd": {"avg_pos_err": hm + 0.01, "avg_pos_err_ci95": 0.005},
                 "paired_vs_ff_pd": {"avg_pos_err": [-0.01, 0.002]}}
    bound = {"rows": [{"formation": "triangle", "leader_table": table, "accel_lower": hm - 0.02,
                       "accel_lower_ci95": 0.003}]}
    paths = []
    for name, data in (("leader", leader), ("followers", followers), ("bound", bound)):
        paths.append(tmp_path / f"{tag}_{name}.json")
        paths[-1].write_text(json.dumps(data))
    return [tag] + [str(p) for p in paths]


def test_the_points_carry_each_files_numbers_and_the_figure_is_drawn(tmp_path):
    from _recipes import load_recipe
    out = load_recipe("margin_tradeoff").main(
        ["--formation", "triangle", "--step-target", "75", "--err-target", "0.08",
         "--point", *_files(tmp_path, "slow", 82.0, 0.062), "--point", *_files(tmp_path, "fast", 74.7, 0.103),
         "--json", str(tmp_path / "o.json"), "--figure", str(tmp_path / "o.png")])
    slow, fast = out["points"]
    assert (slow["steps"], slow["hm"], slow["ff"], slow["floor"]) == pytest.approx((82.0, 0.062, 0.072, 0.042))
    assert fast["label"] == "fast" and fast["hm_minus_ff"] == [-0.01, 0.002] and fast["kappa_accel"] == 1.0
    assert json.loads((tmp_path / "o.json").read_text())["points"][1]["steps"] == 74.7
    assert (tmp_path / "o.png").stat().st_size > 0


@pytest.mark.parametrize("bad, names", [
    ({"formation": "line"}, "--formation"),
    ({"followers_table": "other.pt"}, "different leader tables"),
    (None, "not a readable"),
])
def test_files_about_another_problem_are_one_line(bad, names, tmp_path, capsys):
    from _recipes import load_recipe, one_error_line
    good = _files(tmp_path, "a", 80.0, 0.06)
    other = good[:3] + [str(tmp_path / "missing.json")] if bad is None else _files(tmp_path, "b", 80.0, 0.06, **bad)
    line = one_error_line(load_recipe("margin_tradeoff"), ["--formation", "triangle", "--point", *good, "--point",
                                                           *other], capsys)
    assert names in line
