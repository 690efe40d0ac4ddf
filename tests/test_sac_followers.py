import json

import pytest
import torch
from _recipes import check_warmup_evaluations_skipped

from hhypidrl.agents.followers import FollowerPolicy, follower_view, load_follower_policy
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.checkpoints import load_checkpoint
from hhypidrl.config import ConfigError, FormationConfig, FormationEnvConfig
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.runs import read_scalar
from hhypidrl.training.followers import FollowerTrainer

SMOKE = FollowerSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=2, max_frames=256, max_minutes=0.0,
                          batch_size=16, buffer_size=4096, eval_every_frames=128, eval_episodes=4, hidden=16,
                          critic_warmup_updates=2, keep_buffer=True)


def test_follower_view_splits_agents():
    env = make_formation_env(num_envs=2, leader_policy=PursuitLeader())
    ro = env.rollout(3, break_when_any_done=False).reshape(-1)
    v = follower_view(ro, 1)
    assert v.batch_size == torch.Size([6]) and v["observation"].shape == (6, 20)
    assert torch.equal(v["action"], ro["followers", "action"][:, 1])
    assert torch.equal(v["next", "reward"], ro["next", "followers", "reward"][:, 1])


def test_smoke_train_three_independent_learners(tmp_path):
    trainer = FollowerTrainer(tmp_path / "run", SMOKE.replace(learner="list"), seed=0, progress=False,
                              leader_policy=PursuitLeader())
    team = trainer.team
    assert len(team) == 3 and len({id(a.loss.log_alpha) for a in team.agents}) == 3
    p0 = [a.actor.state_dict() for a in team.agents]
    p0 = [{k: v.clone() for k, v in sd.items()} for sd in p0]
    out = trainer.run()
    assert out["frames"] == 256 and out["updates"] == 2 * 256 // 32
    assert all(len(rb) == 256 for rb in team.buffers)
    for before, agent in zip(p0, team.agents):
        assert any(not torch.equal(before[k], v) for k, v in agent.actor.state_dict().items())
    alphas = [float(a.loss.log_alpha.detach().exp()) for a in team.agents]
    assert all(a != 1.0 for a in alphas)                     # each temperature learned
    run = tmp_path / "run"
    summary = trainer.evals[-1]["summary"]
    assert {"avg_pos_err", "ff_pd_avg_pos_err", "success_rate"} <= set(summary)
    steps, _ = read_scalar(run, "eval/ff_pd_avg_pos_err")
    assert steps[-1] == 256
    policy = load_follower_policy(run / "best.pt")
    assert isinstance(policy, FollowerPolicy) and len(policy.actors) == 3
    assert policy.env_config == trainer.env_cfg.to_dict()        # the config it was trained on travels with it
    resumed = FollowerTrainer(run, resume=True, progress=False, leader_policy=PursuitLeader())
    assert resumed.frames == 256 and all(len(rb) == 256 for rb in resumed.team.buffers)
    assert json.loads((run / "config.json").read_text())["train"]["batch_size"] == 16


def test_evaluations_during_the_critic_warmup_can_be_skipped_and_would_repeat_the_first(tmp_path):
    """Updates come 2 a batch of 32 frames and the actors first learn at update 7: with ``eval_during_warmup =
    False`` the evaluations due at 64 and 96 frames (4 and 6 updates) are skipped, and the run that makes them
    measures the first evaluation's residual again. Checkpoints keep the period."""
    cfg = SMOKE.replace(max_frames=192, eval_every_frames=32, critic_warmup_updates=6)

    def train(every):
        run = tmp_path / f"run_{every}"
        FollowerTrainer(run, cfg.replace(eval_during_warmup=every), seed=0, progress=False,
                        leader_policy=PursuitLeader()).run()
        assert json.loads((run / "checkpoint.json").read_text())["generation"] == 6
        return run
    check_warmup_evaluations_skipped(train, "eval/avg_pos_err", [32, 64, 96, 128, 160, 192], [64, 96])


def test_leader_caused_ends_are_not_terminal_for_the_followers():
    env = make_formation_env(num_envs=8, leader_policy=PursuitLeader(), seed=0)
    ro = env.rollout(120, break_when_any_done=False).reshape(-1)
    ended = ro["next", "done"][:, 0] & ~ro["next", "collision"][:, 0]
    assert ended.any()
    plain, boot = follower_view(ro, 0), follower_view(ro, 0, terminal_key="collision")
    assert plain["next", "terminated"][ended].any()                    # env: reaching the target terminates
    assert not boot["next", "terminated"][ended].any()                 # followers: bootstrapped through
    assert torch.equal(boot["next", "terminated"], ro["next", "collision"])
    assert torch.equal(boot["next", "done"], plain["next", "done"])


@pytest.mark.parametrize("learner", ["team", "list"])
def test_warm_start_starts_from_the_file_actors(tmp_path, learner):
    """``init_actors``: the run's actors are the file's, weight for weight; its first evaluation is the file's policy
    (critic warm-up leaves the actors alone), and a mismatched file is refused before the run folder is touched."""
    source = FollowerTrainer(tmp_path / "src", SMOKE.replace(max_frames=128), seed=1, progress=False,
                             leader_policy=PursuitLeader())
    source.run()
    cfg = SMOKE.replace(learner=learner, init_actors=str(tmp_path / "src" / "best.pt"), max_frames=32,
                        eval_every_frames=32, critic_warmup_updates=10)
    warm = FollowerTrainer(tmp_path / "warm", cfg, seed=5, progress=False, leader_policy=PursuitLeader())
    shipped = load_checkpoint(tmp_path / "src" / "best.pt", "followers")["actors"]
    for mine, theirs in zip(warm.team.actor_states(), shipped):
        assert all(torch.equal(mine[k], theirs[k]) for k in theirs)
    warm.run()
    for mine, theirs in zip(warm.team.actor_states(), shipped):
        assert all(torch.equal(mine[k], theirs[k]) for k in theirs)          # warm-up trained only the critics
    with pytest.raises(ConfigError, match="init_actors = .* holds 3 actors of 20 inputs and width 16; this run needs 4"):
        FollowerTrainer(tmp_path / "sq", cfg, FormationEnvConfig(formation=FormationConfig(name="square")),
                        progress=False, leader_policy=PursuitLeader())
    assert not (tmp_path / "sq").exists()
