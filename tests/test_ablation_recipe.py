"""Smoke test of recipes/ablation.py: a two-run study on local Ray, trained and tested end to end, then
rerun from its folder without redoing anything."""
import json

import pytest
from _recipes import load_recipe

pytest.importorskip("ray")


def _recipe():
    return load_recipe("ablation")


def test_ablation_smoke_study_runs_and_resumes(tmp_path):
    abl = _recipe()
    argv = ["--study", str(tmp_path / "study"), "--formations", "triangle", "--conditions", "disturbed",
            "--cases", "ff+pd+rl", "ff+pd", "--seeds", "1", "--frames-per-run", "96", "--episodes", "4",
            "--num-cpus", "1", "--set", "num_envs=4", "frames_per_batch=8", "batch_size=8", "hidden=16",
            "eval_episodes=2"]
    report = abl.main(argv)
    assert report["runs_expected"] == report["runs_finished"] == 2 and not report["failed"]
    run = tmp_path / "study" / "triangle_disturbed_ff+pd+rl_s0"
    assert (run / "train" / "best.pt").exists() and (run / "train" / "trained.json").exists()
    res = json.loads((run / "result.json").read_text())
    assert res["test"]["episodes"] == 4 and res["train"]["updates"] > 0
    assert res["train"]["frames"] == 96 and res["train"]["stopped_by"] == "max_frames"     # a frame budget
    assert report["stopped_by_wall_cap"] == []
    assert [r["case"] for r in report["rows"]] == ["ff+pd+rl", "ff+pd"]
    table = (tmp_path / "study" / "ablation.md").read_text()
    assert "FF + PD + RL" in table and (tmp_path / "study" / "ablation.png").exists()
    stamp = (run / "result.json").stat().st_mtime_ns
    again = abl.main(argv)
    assert again["rows"] == report["rows"] and (run / "result.json").stat().st_mtime_ns == stamp


def _fake(case: str, seed: int, err: float) -> dict:
    test = {"avg_pos_err": err, "avg_pos_err_ci95": 0.01, "avg_dist_err": err / 2, "avg_dist_err_ci95": 0.01,
            "success_rate": 1.0, "success_rate_ci95_low": 0.98, "success_rate_ci95_high": 1.0}
    return {"params": {"formation": "triangle", "condition": "nominal", "case": case, "seed": seed}, "test": test}


def test_aggregate_uses_student_t_over_seeds_and_states_the_verdict():
    abl = _recipe()
    results = {f"s{s}": _fake("ff+pd+rl", s, e) for s, e in enumerate((0.20, 0.22, 0.24))}
    results["base"] = _fake("ff+pd", 0, 0.30)
    rows = {r["case"]: r for r in abl.aggregate(results)}
    full = rows["ff+pd+rl"]
    # mean 0.22, sample sd 0.02, t(0.975, 2) = 4.3027 -> half-width 4.3027 * 0.02 / sqrt(3)
    assert full["runs"] == 3 and full["over"] == "seeds"
    assert full["avg_pos_err"] == pytest.approx(0.22) and full["avg_pos_err_ci95"] == pytest.approx(0.04968, abs=1e-4)
    assert rows["ff+pd"]["over"] == "episodes" and rows["ff+pd"]["avg_pos_err_ci95"] == 0.01
    assert full["success_rate_interval"] == (1.0, 1.0) and rows["ff+pd"]["success_rate_interval"] == (0.98, 1.0)
    assert abl._fmt(full, "success_rate", 100.0) == "100.0 [100.0, 100.0]"
    verdict = abl._full_vs_ffpd(list(rows.values()))
    assert "-0.080 m" in verdict and "lower" in verdict


def test_error_bars_are_never_negative():
    abl = _recipe()
    zero = {"success_rate": 0.0, "success_rate_ci95": 0.0094, "success_rate_interval": (1.7e-18, 0.0188)}
    assert abl._error_bar(zero, "success_rate", 100.0) == (0.0, pytest.approx(1.88))
    err = {"avg_pos_err": 0.3, "avg_pos_err_ci95": float("nan")}
    assert abl._error_bar(err, "avg_pos_err", 1.0) == (0.0, 0.0) and abl._error_bar(None, "avg_pos_err", 1.0) == (0.0, 0.0)
