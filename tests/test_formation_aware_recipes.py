"""Smoke runs of the issue-12 recipe options: formation-aware leader training, evaluation with the limit."""
import json

import pytest
from _recipes import load_recipe as _recipe

from hhypidrl.agents.leader import load_leader_env_config, load_leader_policy
from hhypidrl.config import ConfigError, disturbance_preset


evaluate_followers, evaluate_leader = _recipe("evaluate_followers"), _recipe("evaluate_leader")
hierarchy_options, sac_leader = _recipe("hierarchy_options"), _recipe("sac_leader")

SMOKE = ["num_envs=4", "frames_per_batch=32", "updates_per_batch=2", "init_random_frames=64", "max_frames=192",
         "max_minutes=0", "batch_size=32", "buffer_size=10000", "eval_every_frames=96", "eval_episodes=4", "hidden=32"]


def test_sac_leader_with_formation_trains_and_its_checkpoint_carries_the_limit(tmp_path):
    run = tmp_path / "run"
    sac_leader.main(["--formation", "line", "--kappa", "0.8", "--observe-limit", "--run-dir", str(run),
                     "--no-progress", "--test-episodes", "4", "--device", "cpu", "--set", *SMOKE])
    feas = json.loads((run / "config.json").read_text())["env"]["feasibility"]
    assert feas["enabled"] and feas["kappa"] == 0.8 and feas["formation"]["name"] == "line" and feas["observe"]
    assert json.loads((run / "final_eval.json").read_text())["episodes"] == 4
    assert load_leader_policy(run / "best.pt").module[0].module[0][0].in_features == 11
    assert load_leader_env_config(run / "best.pt").feasibility.kappa == 0.8
    summary = evaluate_leader.main(["--checkpoint", str(run / "best.pt"), "--episodes", "3", "--device", "cpu"])
    assert summary["episodes"] == 3
    out = evaluate_followers.main(["--formation", "line", "--leader-checkpoint", str(run / "best.pt"),
                                   "--episodes", "3", "--ff-source", "intent", "--no-figures",
                                   "--json", str(tmp_path / "f.json")])
    assert out["config"]["feasibility"]["enabled"] and out["config"]["control"]["ff_source"] == "intent"


def test_sac_leader_rejects_bad_formation_and_lonely_observe(tmp_path):
    with pytest.raises(ConfigError, match="neither a name"):
        sac_leader.main(["--formation", "blob", "--run-dir", str(tmp_path / "a")])
    with pytest.raises(ConfigError, match="--observe-limit needs --formation"):
        sac_leader.main(["--observe-limit", "--run-dir", str(tmp_path / "b")])
    with pytest.raises(ConfigError, match="FeasibilityConfig.kappa"):
        sac_leader.main(["--formation", "triangle", "--kappa", "1.5", "--run-dir", str(tmp_path / "c")])


def test_evaluate_followers_kappa_and_hierarchy_table(tmp_path):
    out = evaluate_followers.main(["--formation", "triangle", "--leader", "pursuit", "--kappa", "0.9",
                                   "--episodes", "4", "--no-figures"])
    feas = out["config"]["feasibility"]
    assert feas["enabled"] and feas["kappa"] == 0.9 and feas["formation"]["name"] == "triangle"
    res = hierarchy_options.main(["--episodes", "4", "--leaders", "pursuit", "--formations", "triangle",
                                  "--gives-way", "speed", "--sweep", "0.7", "--out", str(tmp_path)])
    assert len(res["rows"]) == 4 and len(res["sweep"]) == 2
    assert {r["ff_source"] for r in res["rows"]} == {"backward", "intent"}
    md = (tmp_path / "hierarchy.md").read_text()
    assert "κ = 0.9, speed gives way" in md and "κ = 0.7" in md


def test_evaluate_followers_disturbance_preset_reaches_the_env_and_the_intent_is_late():
    out = evaluate_followers.main(["--formation", "triangle", "--leader", "pursuit", "--ff-source", "intent",
                                   "--disturbance", "disturbed", "--episodes", "4", "--no-figures"])
    assert out["disturbance"] == "disturbed"
    assert out["config"]["disturbance"] == disturbance_preset("disturbed").to_dict()
    nominal = evaluate_followers.main(["--formation", "triangle", "--leader", "pursuit", "--ff-source", "intent",
                                       "--episodes", "4", "--no-figures"])
    assert out["avg_pos_err"] > nominal["avg_pos_err"] + 0.1     # the 1-step delay alone costs ~v dt = 0.3 m
