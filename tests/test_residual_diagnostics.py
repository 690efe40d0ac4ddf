"""Smoke test of recipes/residual_diagnostics.py on a few episodes, with a critic probe of a tiny trained run."""
import importlib.util
import json
from pathlib import Path

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.training.followers import FollowerTrainer

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "residual_diagnostics.py"
TINY = FollowerSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=1, max_frames=64, max_minutes=0.0,
                         batch_size=16, buffer_size=1024, eval_every_frames=10_000, eval_episodes=2, hidden=16,
                         critic_warmup_updates=1)


def test_diagnostics_rows_returns_and_critic_probe(tmp_path):
    FollowerTrainer(tmp_path / "run", TINY, seed=0, progress=False, leader_policy=PursuitLeader()).run()
    spec = importlib.util.spec_from_file_location("residual_diagnostics_recipe", RECIPE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    report = mod.main(["--episodes", "4", "--damping", "1", "--linear", "--gains", "7.5:0.5",
                       "--critic", str(tmp_path / "run"), "--out", str(tmp_path / "out")])
    rows = report["controllers"]
    labels = [r["controller"] for r in rows]
    assert [r["formation"] for r in rows] == ["triangle"] * 4 + ["line"] * 4
    assert labels[0] == "FF + PD" and labels[2] == "FF + PD + damping residual c = 1"
    assert tuple(rows[0]["test"]["avg_pos_err_minus_ff_pd"]) == (0.0, 0.0)  # FF + PD paired with itself
    assert all(r["validation"]["avg_pos_err"] > 0 for r in rows)
    # the damping residual earns more reward than FF + PD for every follower (the documented 899/757/741 > 842/689/671)
    damped, base = (report["returns"][k]["per_follower"] for k in ("FF + PD + damping residual c = 1", "FF + PD"))
    assert all(a > b for a, b in zip(damped, base))
    (critic,) = report["critics"]
    assert critic["updates"] > 0 and len(critic["followers"]) == 3
    assert all(-1.0 <= f["cos_grad_astar"] <= 1.0 for f in critic["followers"])
    saved = json.loads((tmp_path / "out" / "diagnostics.json").read_text())
    assert saved["episodes"] == 4 and "| line | FF + PD |" in (tmp_path / "out" / "diagnostics.md").read_text()
