"""An outside learner on the Gymnasium export: a seconds-long Stable-Baselines3 SAC run through the recipe,
scored by our evaluator, and the adapter that makes an SB3 model a TensorDict policy."""
import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from hhypidrl.envs import make_leader_env
from hhypidrl.gym import LEADER_NAV_ID
from hhypidrl.gym.sb3 import SB3Policy


def _recipe(name):
    path = Path(__file__).resolve().parents[1] / "recipes" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sb3_adapter_is_the_models_deterministic_action():
    model = SAC("MlpPolicy", gym.make(LEADER_NAV_ID), policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu")
    td = make_leader_env(num_envs=5, seed=0).reset()
    out = SB3Policy(model)(td)
    expected, _ = model.predict(td["observation"].numpy(), deterministic=True)
    assert out["action"].shape == (5, 2) and out["action"].dtype == torch.float32
    np.testing.assert_array_equal(out["action"].numpy(), expected)
    assert out["action"].abs().max() <= 1.0


def test_sb3_recipe_smoke_writes_evaluate_leader_keys(tmp_path):
    run, out = tmp_path / "run", tmp_path / "sb3.json"
    summary = _recipe("sb3_leader").main([
        "--timesteps", "400", "--n-envs", "2", "--learning-starts", "100", "--batch-size", "32", "--net-arch", "16",
        "16", "--eval-every", "200", "--eval-episodes", "3", "--test-episodes", "3", "--run-dir", str(run),
        "--json", str(out), "--logger", "tensorboard", "--no-progress", "--device", "cpu"])
    ours = _recipe("evaluate_leader").main(["--episodes", "3", "--json", str(tmp_path / "ours.json"),
                                            "--device", "cpu"])
    saved = json.loads(out.read_text())
    assert set(ours) | {"train_wall_s"} <= set(saved)
    assert saved["episodes"] == 3 and saved["seed"] == 0 and 0.0 <= saved["success_rate"] <= 1.0
    assert saved["train_timesteps"] == 400 and saved["train_wall_s"] > 0 and summary["avg_steps"] == saved["avg_steps"]
    assert [v["timesteps"] for v in saved["validation"]] == [200, 400]
    for name in ("config.json", "best_model.zip", "final_model.zip", "logs/progress.csv",
                 "figures/test_trajectories.png", "final_eval.json"):
        assert (run / name).exists(), name
    events = list((run / "logs").glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events[0]))
    acc.Reload()
    assert {"eval/success_rate", "train/actor_loss", "train/ent_coef"} <= set(acc.Tags()["scalars"])
