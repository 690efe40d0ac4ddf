"""Tiny runs of each benchmark script, and the numpy baseline checked against FormationEnv."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.envs import make_formation_env

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCH))

from numpy_formation_env import NumpyFormationEnv  # noqa: E402


def _run(script: str, *args: str) -> None:
    subprocess.run([sys.executable, str(BENCH / script), *args], check=True, capture_output=True, timeout=240)


def test_env_throughput_writes_rows(tmp_path):
    out = tmp_path / "env.json"
    _run("env_throughput.py", "--sizes", "2", "--seconds", "0.05", "--repeats", "1", "--device", "cpu",
         "--preview", "3", "--json", str(out))
    rows = json.loads(out.read_text())
    assert [r["B"] for r in rows if r.get("preview") == 3] == [2]
    kinds = {(r["env"], r["transforms"], r["leader_policy"]) for r in rows}
    assert ("formation", True, "mlp") in kinds and ("formation", False, "none") in kinds
    assert ("leader", True, "none") in kinds and any(r["env"] == "numpy_baseline" for r in rows)
    assert all(r["env_steps_per_s"] > 0 and {"B", "loadavg"} <= set(r) for r in rows)


def test_sac_update_writes_times(tmp_path):
    out = tmp_path / "sac.json"
    _run("sac_update.py", "--iters", "2", "--batch", "16", "--follower-batch", "8", "--hidden", "16",
         "--collector-batches", "1", "--json", str(out))
    res = json.loads(out.read_text())
    for key in ("torchrl_ms", "plain_torch_ms", "followers_ms", "followers_list_ms", "collector_frames_per_s",
                "followers_gflop", "followers_matmul_ms"):
        assert res[key] > 0
    # three followers of batch 8, obs 20 against one agent of batch 16, obs 8: more matmul work, counted
    assert 1.0 < res["gflop_followers_over_torchrl"] < 3.0


def _fake_run(root: Path, logs: dict) -> Path:
    for name, rows in logs.items():
        path = root / "logs" / "scalars" / f"{name}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{s},{v}\n" for s, v in rows))
    return root


def test_time_to_success_reads_first_hit(tmp_path):
    leader = _fake_run(tmp_path / "l", {"eval/success_rate": [(64, 0.0), (128, 0.995), (192, 1.0)],
                                        "eval/wall_s": [(64, 1.0), (128, 2.0), (192, 3.0)],
                                        "eval/updates": [(64, 0), (128, 10), (192, 20)]})
    fol = _fake_run(tmp_path / "f", {"eval/avg_pos_err": [(10, 0.5), (20, 0.3), (30, 0.45), (40, 0.35), (50, 0.3)],
                                     "eval/ff_pd_avg_pos_err": [(s, 0.4) for s in (10, 20, 30, 40, 50)],
                                     "eval/wall_s": [(10, 5.0), (20, 9.0), (30, 13.0), (40, 17.0), (50, 21.0)],
                                     "eval/updates": [(10, 1), (20, 2), (30, 3), (40, 4), (50, 5)]})
    sys.path.insert(0, str(BENCH))
    import time_to_success
    rows = time_to_success.main(["--leader", str(leader), "--followers", str(fol), "--plot", str(tmp_path / "c.png")])
    assert (tmp_path / "c.png").stat().st_size > 0
    assert (rows[0]["frames"], rows[0]["wall_s"], rows[0]["updates"]) == (128, 2.0, 10)
    assert (rows[1]["frames"], rows[1]["wall_s"]) == (20, 9.0)  # first evaluation below FF + PD
    assert (rows[2]["frames"], rows[2]["wall_s"]) == (40, 17.0)  # below at every evaluation from then on


@pytest.mark.parametrize("residual", [0.0, 0.7])
def test_numpy_baseline_matches_formation_env(residual):
    env = make_formation_env(num_envs=1, seed=2, leader_policy=PursuitLeader())
    td = env.reset()
    ref = NumpyFormationEnv()
    obs = ref.set_state(td["leader_pose"][0].tolist(), td["leader_target"][0].tolist(),
                        td["followers", "position"][0].tolist())
    np.testing.assert_allclose(obs, td["followers", "observation"][0].numpy(), atol=1e-5)
    action = np.full((3, 2), residual, np.float32)
    with torch.no_grad():
        for _ in range(40):
            td.set(("followers", "action"), torch.as_tensor(action).unsqueeze(0))
            out, td = env.step_and_maybe_reset(td)
            obs, reward, term, trunc, _ = ref.step(action)
            nxt = out["next"]
            np.testing.assert_allclose(obs, nxt["followers", "observation"][0].numpy(), atol=2e-4)
            np.testing.assert_allclose(reward, nxt["followers", "reward"][0, :, 0].numpy(), rtol=1e-4, atol=2e-4)
            assert term == bool(nxt["terminated"][0, 0])
            if term:
                break


def test_formation_step_profile_reports_every_part(tmp_path):
    out = tmp_path / "profile.json"
    _run("formation_step_profile.py", "--B", "8", "--reset-rows", "2", "--calls", "2", "--repeats", "1",
         "--no-compile", "--json", str(out))
    rep = json.loads(out.read_text())
    parts = {"base_step_ms", "env_step_ms", "base_reset_ms", "torchrl_where_merge_ms", "row_merge_ms",
             "maybe_reset_ms", "step_and_maybe_reset_ms"}
    assert parts <= set(rep) and all(rep[k] > 0 for k in parts)


def _fake_follower_run(root: Path, learner: str, seed: int, errs: list, test_err: float) -> Path:
    frames = [10 * (k + 1) for k in range(len(errs))]
    _fake_run(root, {"eval/avg_pos_err": list(zip(frames, errs)), "eval/ff_pd_avg_pos_err": [(f, 0.4) for f in frames],
                     "eval/wall_s": [(f, f / 2) for f in frames], "eval/updates": [(f, f) for f in frames]})
    (root / "config.json").write_text(json.dumps({"seed": seed, "train": {"learner": learner},
                                                  "env": {"formation": {"name": "triangle"}}}))
    test = {"hm-drl": {"avg_pos_err": test_err, "avg_dist_err": test_err / 2, "success_rate": 1.0},
            "ff+pd": {"avg_pos_err": 0.4}}
    (root / "final_eval.json").write_text(json.dumps({"train_wall_s": 100.0 + seed, "updates": 7, "triangle": test}))
    return root


def test_learner_curves_per_evaluation_comparison(tmp_path):
    import learner_curves
    team = [_fake_follower_run(tmp_path / f"t{s}", "team", s, [0.5, 0.3 + 0.01 * s, 0.35], 0.30 + 0.01 * s)
            for s in range(3)]
    lst = [_fake_follower_run(tmp_path / f"l{s}", "list", s, [0.5, 0.9 + 0.01 * s, 0.35], 0.31 + 0.01 * s)
           for s in range(3)]
    out = learner_curves.main(["--team", *map(str, team), "--list", *map(str, lst), "--plot", str(tmp_path / "p.png")])
    per = out["comparison"]["per_eval"]
    assert [e["holds_zero"] for e in per] == [True, False, True]     # identical, far apart, identical
    assert out["comparison"]["share_of_evals_holding_zero"] == pytest.approx(2 / 3)
    assert out["comparison"]["test_avg_pos_err"]["team_minus_list"][0] == pytest.approx(-0.01)
    assert [r["sustained"]["frames"] for r in out["team"]] == [20, 20, 20]
    assert (tmp_path / "p.png").stat().st_size > 0


def test_leader_under_a_limit_that_never_binds_drives_as_the_speed_limit_leader(tmp_path):
    """The widened leader reads zero weights on the acceleration features, so under an acceleration limit too loose
    to bind it drives the episodes of the speed-limit leader in its own env: same successes, same steps."""
    from leader_under_accel import main as under_accel

    from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config, load_leader_policy
    from hhypidrl.leader_eval import evaluate_leader
    path = formation_aware_leader_path("triangle")
    own, _ = evaluate_leader(load_leader_policy(path), episodes=6, seed=3, config=load_leader_env_config(path))
    out = under_accel(["--follower-accel", "1000", "--episodes", "6", "--seed", "3", "--hold-shares", "0.5",
                       "--json", str(tmp_path / "u.json")])
    row = json.loads((tmp_path / "u.json").read_text())["rows"][0]
    # zero weights add exact zeros, but the wider matmul may round in another order: allow a step's difference
    assert row["success_rate"] == own["success_rate"] and row["avg_steps"] == pytest.approx(own["avg_steps"], abs=1 / 6)
    assert out["rows"][0]["hold_share"] == 0.5


def test_leader_escape_holds_still_while_steering_and_lists_the_failed_episodes(tmp_path):
    """The scripted turn: while the speed is held at 0 the leader neither moves nor turns (its yaw rate is
    ``v tan(phi) / L``); after it, it turns at the speed the limit allows. The benchmark lists exactly the episodes
    the leader failed."""
    from leader_escape import main as escape, scripted_turn

    from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config
    config = load_leader_env_config(formation_aware_leader_path("triangle", 3.0))
    still = scripted_turn(config, 6, 0, 1.0, hold_steps=5, accel=0.1, steps=5)
    # the heading is wrapped each step (remainder, possibly fused differently on another CPU): a float32 ulp of pi
    assert still["inside"].all() and still["turned"].abs().max() <= 1e-6 and still["speed"].abs().max() == 0
    moving = scripted_turn(config, 6, 0, -1.0, hold_steps=5, accel=0.1, steps=40)
    assert (moving["turned"] > 0.5).all() and (moving["speed"] > 0).all()
    out = escape(["--episodes", "20", "--steps", "30", "--json", str(tmp_path / "e.json")])
    saved = json.loads((tmp_path / "e.json").read_text())
    assert len(saved["failed"]) == round((1 - out["success_rate"]) * 20)
    assert saved["saved_by_scripted_turn"] <= len(saved["failed"])


def test_leader_exit_steps_lists_the_episodes_the_env_ends_out_of_bounds(tmp_path):
    """The exit-step benchmark's episodes are the ones the leader evaluator counts as neither reached nor timed out,
    and each is listed with a step inside the episode."""
    from leader_exit_steps import main as exits

    from hhypidrl.agents.leader import formation_aware_leader_path, load_leader_env_config, load_leader_policy
    from hhypidrl.leader_eval import evaluate_leader
    out = exits(["--formations", "line", "--edge-starts", "1", "--episodes", "40", "--seed", "12345",
                 "--json", str(tmp_path / "x.json")])
    row = out["line_edge1"]
    assert json.loads((tmp_path / "x.json").read_text())["line_edge1"] == row
    assert row["exits"] == len(row["exit_steps"]) == len(row["gated"]) >= 1
    assert all(1 <= s <= 300 for s in row["exit_steps"])
    path = formation_aware_leader_path("line", 3.0)
    cfg = load_leader_env_config(path)
    cfg = cfg.replace(robot=cfg.robot.replace(edge_start_share=1.0),
                      feasibility=cfg.feasibility.replace(accel_axis_fallback=True))
    summary, _ = evaluate_leader(load_leader_policy(path), episodes=40, seed=12345, config=cfg)
    assert row["exits"] + row["timeouts"] == round((1 - summary["success_rate"]) * 40)
