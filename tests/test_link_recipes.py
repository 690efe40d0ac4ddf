"""recipes/delay_sweep.py and compare_hierarchies --link (issue 20): smoke runs that check what they measure."""
from __future__ import annotations

import json

import pytest

from hhypidrl.agents.followers import link_tag, load_follower_policy, shipped_followers_path
from hhypidrl.config import ControlConfig

from _recipes import load_recipe


def test_delay_sweep_writes_rows_and_the_plan_removes_the_delay(tmp_path):
    out = load_recipe("delay_sweep").main(["--formations", "triangle", "--stacks", "ff+pd", "ff+pd+kalman+plan",
                                           "ff+p-deadbeat+kalman+plan", "--delays", "0", "3", "--noises", "0.05",
                                           "--episodes", "4", "--no-progress", "--out", str(tmp_path)])
    rows = json.loads((tmp_path / "delay_sweep.json").read_text())["rows"]
    assert len(rows) == len(out["rows"]) == 3 * 3
    assert (tmp_path / "delay_sweep.png").stat().st_size > 10_000
    err = {(r["stack"], r["axis"], r["value"]): r["avg_pos_err"] for r in rows}
    assert err[("FF + PD + kalman + plan", "leader_delay", 3)] < 0.5 * err[("FF + PD", "leader_delay", 3)]
    assert abs(err[("FF + PD + kalman + plan", "leader_delay", 0)] - err[("FF + PD", "leader_delay", 0)]) < 1e-4
    # deadbeat gains on the same stack: at the floor without delay (docs/gains.md), still below the paper's at k = 3
    deadbeat = "FF + P (deadbeat) + kalman + plan"
    assert err[(deadbeat, "leader_delay", 0)] < 0.2 * err[("FF + PD", "leader_delay", 0)]
    assert err[(deadbeat, "leader_delay", 3)] < err[("FF + PD + kalman + plan", "leader_delay", 3)]


def test_compare_hierarchies_link_column(tmp_path):
    stand_in = shipped_followers_path("triangle", "formation-aware")
    out = load_recipe("compare_hierarchies").main(["--formations", "triangle", "--conditions", "disturbed", "--link",
                                                   "--link-residual", f"triangle:{stand_in}", "--episodes", "4",
                                                   "--out", str(tmp_path)])
    cell = out["cells"][0]
    d = cell["paired"]["ff+pd: link-aware - formation-aware"]["avg_pos_err"]
    assert d[0] < -0.1, "the plan, the estimator and the observer remove most of what `disturbed` costs FF + PD"
    assert "link-aware" in (tmp_path / "hierarchies.md").read_text()


def test_link_tag_names_the_stack():
    assert link_tag(ControlConfig()) == ""
    tag = link_tag(ControlConfig(leader_estimator="kalman", leader_plan=True, disturbance_observer=True))
    assert tag == "_kalman_plan_dob"
    assert shipped_followers_path("line", "formation-aware", "disturbed", None, tag).name == \
        "followers_line_fa_disturbed_kalman_plan_dob.pt"


@pytest.mark.parametrize("formation", ["triangle", "line"])
def test_the_shipped_link_residual_is_picked_and_was_trained_on_its_stack(formation):
    out = load_recipe("evaluate_followers").main([
        "--controller", "hm-drl", "--leader", "formation-aware", "--formation", formation, "--disturbance", "disturbed",
        "--estimator", "kalman", "--observer", "on", "--leader-plan", "--episodes", "2", "--no-figures"])
    assert out["episodes"] == 2
    trained = load_follower_policy(shipped_followers_path(formation, "formation-aware", "disturbed", None,
                                                          "_kalman_plan_dob")).env_config
    ctl = trained["control"]
    assert (ctl["leader_estimator"], ctl["leader_plan"], ctl["disturbance_observer"]) == ("kalman", True, True)
    assert trained["disturbance"]["leader_delay"] == 1 and trained["formation"]["name"] == formation
