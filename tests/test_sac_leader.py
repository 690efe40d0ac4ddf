import json

import pytest
import torch

from tensordict import TensorDict

from hhypidrl.agents.leader import load_leader_policy
from hhypidrl.config import ConfigError, FeasibilityConfig, FormationConfig, LeaderEnvConfig, LeaderSACConfig
from hhypidrl.runs import read_scalar
from hhypidrl.training.leader import LeaderTrainer

SMOKE = LeaderSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=2, init_random_frames=64,
                        max_frames=320, max_minutes=0.0, batch_size=32, buffer_size=10_000, eval_every_frames=160,
                        eval_episodes=4, hidden=32, keep_buffer=True)


def test_smoke_train_resume_and_load(tmp_path):
    trainer = LeaderTrainer(tmp_path / "run", SMOKE, seed=0, progress=False)
    before = {k: v.clone() for k, v in trainer.agent.actor.state_dict().items()}
    out = trainer.run()
    assert out["frames"] == 320 and out["updates"] == 2 * ((320 - 64) // 32 + 1)
    changed = any(not torch.equal(before[k], v) for k, v in trainer.agent.actor.state_dict().items())
    assert changed, "no SAC update reached the actor"
    run = tmp_path / "run"
    for f in ("config.json", "checkpoint.json", "best.pt", "evals.pt", "ckpt"):
        assert (run / f).exists(), f
    assert json.loads((run / "config.json").read_text())["train"]["max_frames"] == 320
    steps, values = read_scalar(run, "eval/success_rate")
    assert steps[-1] == 320 and len(values) >= 2
    policy = load_leader_policy(run / "best.pt")
    assert policy.module[0].module[0][0].in_features == 8

    with pytest.raises(FileExistsError):
        LeaderTrainer(run, SMOKE, progress=False)
    resumed = LeaderTrainer(run, resume=True, progress=False)
    assert resumed.frames == 320 and len(resumed.buffer) == 320
    with pytest.raises(ValueError, match="batch_size"):
        resumed.extend_budget(batch_size=resumed.cfg.batch_size + 1)
    resumed.extend_budget(max_frames=480, batch_size=resumed.cfg.batch_size)  # repeating a fixed value is fine
    assert json.loads((run / "config.json").read_text())["train"]["max_frames"] == 480
    out = resumed.run()
    assert out["frames"] == 480 and out["updates"] == 18 + 2 * 160 // 32
    ep_steps, _ = read_scalar(run, "episode/reward")
    assert ep_steps == sorted(set(ep_steps))     # no duplicated episode rows after resume


def test_warm_start_widens_a_narrower_leader_and_critic_warmup_keeps_it(tmp_path):
    """``init_actor``: a leader trained without the limit's features starts a run that observes them; the new
    features get zero weights, so it acts as the source did on the source's part of the observation, and critic
    warm-up leaves it alone. A wider or other-width file is refused before the run folder is touched."""
    source = LeaderTrainer(tmp_path / "src", SMOKE, seed=1, progress=False)
    source.run()
    src_file = tmp_path / "src" / "best.pt"
    env = LeaderEnvConfig(feasibility=FeasibilityConfig(enabled=True, formation=FormationConfig(name="triangle"),
                                                        observe=True, follower_max_accel=3.0))
    cfg = SMOKE.replace(init_actor=str(src_file), critic_warmup_updates=10**6, max_frames=128)
    warm = LeaderTrainer(tmp_path / "warm", cfg, env, seed=5, progress=False)
    before = {k: v.clone() for k, v in warm.agent.actor.state_dict().items()}
    obs = torch.randn(32, 15)
    theirs = load_leader_policy(src_file)(TensorDict(observation=obs[:, :8], batch_size=[32]))["action"]
    mine = warm.agent.actor(TensorDict(observation=obs, batch_size=[32]))["action"]
    assert torch.allclose(mine, theirs, atol=1e-6)
    warm.run()
    assert all(torch.equal(before[k], v) for k, v in warm.agent.actor.state_dict().items())
    with pytest.raises(ConfigError, match=r"init_actor = .* reads 8 observation values with width 32; this run "
                                          r"needs at most 15 values \(its observation\) and width 64"):
        LeaderTrainer(tmp_path / "wide", cfg.replace(hidden=64), env, progress=False)
    assert not (tmp_path / "wide").exists()
