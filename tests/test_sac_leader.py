import json

import pytest
import torch

from tensordict import TensorDict

from _recipes import check_warmup_evaluations_skipped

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


def test_evaluations_during_the_critic_warmup_can_be_skipped_and_would_repeat_the_first(tmp_path):
    """Updates come 2 a batch of 32 frames from the first batch on and the actor first learns at update 7: with
    ``eval_during_warmup = False`` the evaluations due at 64 and 96 frames (4 and 6 updates) are skipped, and the
    run that makes them measures the first evaluation's leader again. Checkpoints keep the period."""
    cfg = SMOKE.replace(max_frames=192, eval_every_frames=32, init_random_frames=32, critic_warmup_updates=6,
                        stop_after_evals=0)

    def train(every):
        run = tmp_path / f"run_{every}"
        LeaderTrainer(run, cfg.replace(eval_during_warmup=every), seed=0, progress=False).run()
        assert json.loads((run / "checkpoint.json").read_text())["generation"] == 6
        return run
    check_warmup_evaluations_skipped(train, "eval/avg_reward", [32, 64, 96, 128, 160, 192], [64, 96])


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


def test_behaviour_cloning_term_is_zero_at_the_start_and_pulls_a_moved_actor_back(tmp_path):
    """``bc_weight``: the term is ``w`` times the squared distance of the deterministic actions (``tanh`` of
    ``loc``), computed here by hand; it is 0 while the actor is its start, its gradient step moves a perturbed actor
    back toward the start, and the trainer's losses log it. Without ``init_actor`` it is refused in one line."""
    source = LeaderTrainer(tmp_path / "src", SMOKE, seed=1, progress=False)
    source.run()
    cfg = SMOKE.replace(init_actor=str(tmp_path / "src" / "best.pt"), bc_weight=7.0, max_frames=128)
    tuned = LeaderTrainer(tmp_path / "bc", cfg, seed=2, progress=False)
    bc, obs = tuned.agent.bc, TensorDict(observation=torch.randn(64, 8), batch_size=[64])
    assert bc(obs).item() == 0.0
    with torch.no_grad():
        for p in tuned.agent.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    net = tuned.agent.actor.module[0]
    ref = load_leader_policy(tmp_path / "src" / "best.pt").module[0]
    by_hand = 7.0 * (torch.tanh(net(obs.clone())["loc"]) - torch.tanh(ref(obs.clone())["loc"])).square().sum(-1).mean()
    before = bc(obs)
    assert before.item() == pytest.approx(by_hand.item(), rel=1e-5) and before.item() > 0
    opt = torch.optim.SGD(tuned.agent.actor.parameters(), lr=1e-3)
    opt.zero_grad()
    before.backward()
    opt.step()
    assert bc(obs).item() < before.item()
    tuned.run()
    steps, values = read_scalar(tmp_path / "bc", "train/loss_bc")
    assert len(values) > 0 and all(v >= 0 for v in values)
    with pytest.raises(ConfigError, match="LeaderSACConfig.bc_weight = 7 clones init_actor's actions: give init_actor"):
        SMOKE.replace(bc_weight=7.0)


def test_train_spawn_margin_moves_only_the_collectors_starts(tmp_path):
    """``train_spawn_margin`` (and ``train_edge_start_share``): the collector's worlds start anywhere in ``[m, W - m]`` (some closer to the edge than
    the env's 2 m), the saved env config keeps the env's margin for validation and tests, and a margin that
    leaves no spawn area is refused naming the field before the run folder exists."""
    cfg = SMOKE.replace(train_spawn_margin=0.5, train_edge_start_share=0.5, max_frames=64)
    trainer = LeaderTrainer(tmp_path / "m", cfg, seed=0, progress=False)
    env = trainer.make_env(0)
    assert env.base_env.config.robot.edge_start_share == 0.5
    starts = torch.cat([env.reset()["pose"][:, :2] for _ in range(50)])
    assert starts.min() >= 0.5 and starts.max() <= 19.5
    assert (starts < 2.0).any() or (starts > 18.0).any()
    trainer.run()
    saved = json.loads((tmp_path / "m" / "config.json").read_text())
    assert saved["env"]["robot"]["spawn_margin"] == 2.0 and saved["train"]["train_spawn_margin"] == 0.5
    assert saved["env"]["robot"]["edge_start_share"] == 0.0 and saved["train"]["train_edge_start_share"] == 0.5
    with pytest.raises(ConfigError, match=r"LeaderSACConfig.train_spawn_margin = 12: LeaderConfig.spawn_margin = 12.0 "
                                          r"leaves no spawn area"):
        LeaderTrainer(tmp_path / "bad", SMOKE.replace(train_spawn_margin=12.0), progress=False)
    with pytest.raises(ConfigError, match=r"^LeaderSACConfig.train_spawn_margin = 12: "):   # only the field at fault
        LeaderTrainer(tmp_path / "bad", SMOKE.replace(train_spawn_margin=12.0, train_edge_start_share=0.5),
                      progress=False)
    assert not (tmp_path / "bad").exists()


def test_bc_override_clones_a_scripted_action_where_it_acts():
    """``BehaviourCloning(..., override=...)``: where the rule acts the target is the rule's action, elsewhere the
    reference's, checked against the hand computation; the trainer builds it from ``bc_escape``, which needs
    ``bc_weight`` and an observed limit, each refused in one line."""
    from hhypidrl.agents.sac import BehaviourCloning, make_actor
    torch.manual_seed(0)
    actor = make_actor(15, 2, 16)
    rows = torch.tensor([True, False, True, False])
    scripted = torch.tensor([[-1.0, 1.0]] * 4)
    bc = BehaviourCloning(actor, actor, 3.0, override=lambda obs: (rows, scripted))
    obs = TensorDict(observation=torch.randn(4, 15), batch_size=[4])
    act = torch.tanh(actor.module[0](obs.clone())["loc"]).detach()
    by_hand = 3.0 * torch.where(rows.unsqueeze(-1), act - scripted, torch.zeros_like(act)).square().sum(-1).mean()
    assert bc(obs).item() == pytest.approx(by_hand.item(), rel=1e-5) and by_hand.item() > 0
    assert BehaviourCloning(actor, actor, 3.0)(obs).item() == 0.0
    with pytest.raises(ConfigError, match="LeaderSACConfig.bc_escape clones the edge escape through the "
                                          "behaviour-cloning term: give bc_weight > 0"):
        LeaderSACConfig(bc_escape=True)
    with pytest.raises(ConfigError, match="LeaderSACConfig.bc_escape clones the edge escape, which reads the steering "
                                          "angle: the leader must observe its limit"):
        LeaderTrainer("unused", LeaderSACConfig(bc_escape=True, bc_weight=1.0, init_actor="x.pt"), progress=False)
