"""Smoke test of recipes/ablation.py: a two-run study on local Ray, trained and tested end to end, then
rerun from its folder without redoing anything."""
import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("ray")
RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ablation.py"


def _recipe():
    spec = importlib.util.spec_from_file_location("ablation_recipe", RECIPE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ablation_smoke_study_runs_and_resumes(tmp_path):
    abl = _recipe()
    argv = ["--study", str(tmp_path / "study"), "--formations", "triangle", "--conditions", "disturbed",
            "--cases", "ff+pd+rl", "ff+pd", "--seeds", "1", "--minutes-per-run", "0.02", "--episodes", "4",
            "--num-cpus", "1", "--set", "num_envs=4", "frames_per_batch=8", "batch_size=8", "hidden=16",
            "eval_episodes=2"]
    report = abl.main(argv)
    assert report["runs_expected"] == report["runs_finished"] == 2 and not report["failed"]
    run = tmp_path / "study" / "triangle_disturbed_ff+pd+rl_s0"
    assert (run / "train" / "best.pt").exists() and (run / "train" / "trained.json").exists()
    res = json.loads((run / "result.json").read_text())
    assert res["test"]["episodes"] == 4 and res["train"]["updates"] > 0
    assert [r["case"] for r in report["rows"]] == ["ff+pd+rl", "ff+pd"]
    table = (tmp_path / "study" / "ablation.md").read_text()
    assert "FF + PD + RL" in table and (tmp_path / "study" / "ablation.png").exists()
    stamp = (run / "result.json").stat().st_mtime_ns
    again = abl.main(argv)
    assert again["rows"] == report["rows"] and (run / "result.json").stat().st_mtime_ns == stamp
