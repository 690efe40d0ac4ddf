"""The batched follower team against the list of N learners it replaces: same update, same checkpoints."""
import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from hhypidrl.agents.followers import FollowerTeam, load_follower_policy, shipped_followers_path
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.agents.team import BatchedFollowerTeam, TeamPolicy
from hhypidrl.checkpoints import load_checkpoint
from hhypidrl.training.base import trainer_state
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.training.followers import FollowerTrainer

N, OBS, B, FILL = 3, 20, 16, 64
KW = dict(hidden=32, gamma=0.8, tau=0.05, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-2, target_entropy=-1.5,
          batch_size=B, buffer_size=FILL, actor_init_scale=0.5)


def _pair(critic="mlp", hold=1):
    """A list team and a batched team holding the same initial weights, the temperatures unequal."""
    torch.manual_seed(0)
    ref = FollowerTeam(N, OBS, critic=critic, hold=hold, **KW)
    with torch.no_grad():
        for agent, log_alpha in zip(ref.agents, (-1.0, 0.0, 0.5)):
            agent.loss.log_alpha.fill_(log_alpha)
    team = BatchedFollowerTeam(N, OBS, critic=critic, hold=hold, **KW)
    team.load_state_dict(ref.state_dict())
    return ref, team


def _batches(seed, hold):
    """One fixed minibatch per follower with uneven IS weights, some terminal states and, held, 1-3 step gaps."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(N):
        term = torch.rand(B, 1, generator=g) < 0.2
        nxt = TensorDict(observation=torch.randn(B, OBS, generator=g), reward=torch.randn(B, 1, generator=g),
                         done=term | (torch.rand(B, 1, generator=g) < 0.1), terminated=term, batch_size=[B])
        td = TensorDict(observation=torch.randn(B, OBS, generator=g), action=torch.rand(B, 2, generator=g) * 2 - 1,
                        next=nxt, priority_weight=torch.rand(B, generator=g) * 0.9 + 0.1,
                        index=torch.randperm(FILL, generator=g)[:B], batch_size=[B])
        if hold > 1:
            td.set("steps_to_next_obs", torch.randint(1, hold + 1, (B, 1), generator=g))
        out.append(td)
    return out


@pytest.fixture
def fixed_noise(monkeypatch):
    """The Gaussian draw as a fixed function of its mean and scale, so that an action does not depend on how
    many agents were sampled in one call (the list draws per follower, the team once for all)."""
    def rsample(self, sample_shape=torch.Size()):
        eps = torch.sin(7.0 * self.loc.detach() + 3.0 * self.scale.detach() + 1.0)
        return self.loc + eps.expand(torch.Size(sample_shape) + eps.shape) * self.scale
    monkeypatch.setattr(torch.distributions.Normal, "rsample", rsample)


def _fill(learner, seed=1):
    g = torch.Generator().manual_seed(seed)
    for rb in learner.buffers:
        z = torch.zeros(FILL, 1, dtype=torch.bool)
        rb.extend(TensorDict(observation=torch.randn(FILL, OBS, generator=g), action=torch.zeros(FILL, 2),
                             next=TensorDict(observation=torch.randn(FILL, OBS, generator=g),
                                             reward=torch.randn(FILL, 1, generator=g), done=z, terminated=z.clone(),
                                             batch_size=[FILL]), batch_size=[FILL]))


def _assert_same_state(ref_state, team_state, atol):
    for i, (a, b) in enumerate(zip(ref_state["agents"], team_state["agents"])):
        assert a["loss"].keys() == b["loss"].keys()
        for k in a["loss"]:
            torch.testing.assert_close(b["loss"][k], a["loss"][k].cpu(), rtol=1e-4, atol=atol, msg=f"f{i} {k}")
        for name in ("optim_actor", "optim_critic", "optim_alpha"):
            sa, sb = a[name]["state"], b[name]["state"]
            assert sa.keys() == sb.keys(), f"f{i} {name}"
            for idx in sa:
                for k in sa[idx]:
                    torch.testing.assert_close(sb[idx][k], sa[idx][k], rtol=1e-4, atol=atol, msg=f"f{i} {name} {k}")


@pytest.mark.parametrize("critic,hold", [("mlp", 1), ("mlp", 3), ("quadratic", 1)])
def test_one_batched_update_equals_the_list_of_learners(fixed_noise, critic, hold):
    ref, team = _pair(critic, hold)
    _fill(ref)
    _fill(team)
    start = team.state_dict()
    for step, critic_only in enumerate((True, False, False)):       # a warm-up step, then two full ones
        ref_batches = _batches(10 + step, hold)
        team_batches = [b.clone() for b in ref_batches]
        ref_out = [agent.update(b, critic_only=critic_only) for agent, b in zip(ref.agents, ref_batches)]
        team_out = team.learn(team_batches, critic_only=critic_only)
        for i in range(N):
            for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha"):
                torch.testing.assert_close(team_out[i][k], ref_out[i][k], rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(team_batches[i]["td_error"], ref_batches[i]["td_error"], rtol=1e-4, atol=1e-5)
        for learner, batches in ((ref, ref_batches), (team, team_batches)):
            for rb, b in zip(learner.buffers, batches):
                rb.update_tensordict_priority(b)
        for rb_ref, rb_team in zip(ref.buffers, team.buffers):
            idx = torch.arange(FILL)
            torch.testing.assert_close(torch.as_tensor(rb_team.sampler._sum_tree[idx]),
                                       torch.as_tensor(rb_ref.sampler._sum_tree[idx]), rtol=1e-4, atol=1e-6)
    _assert_same_state(ref.state_dict(), team.state_dict(), atol=2e-6)
    alphas = team.loss.log_alpha.detach().exp()
    torch.testing.assert_close(alphas, torch.stack([a.loss.log_alpha.detach().exp() for a in ref.agents]))
    assert len(set(alphas.tolist())) == N
    moved = [(start["agents"][i]["loss"][k] - team.state_dict()["agents"][i]["loss"][k]).abs().max()
             for i in range(N) for k in start["agents"][i]["loss"] if "actor_network" in k]
    assert min(moved) > 1e-4                                                   # the check compares real steps


def test_the_team_samples_its_own_buffers_and_refreshes_their_priorities():
    _, team = _pair()
    _fill(team)
    before = [torch.as_tensor(rb.sampler._sum_tree[torch.arange(FILL)]).clone() for rb in team.buffers]
    losses = team.update(0)
    assert len(losses) == N and all(torch.isfinite(v).all() for d in losses for v in d.values())
    for rb, old in zip(team.buffers, before):
        now = torch.as_tensor(rb.sampler._sum_tree[torch.arange(FILL)])
        assert 0 < int((now != old).sum()) <= B                 # only that follower's sampled rows changed


def test_critic_levels_set_each_followers_value_bias():
    ref, team = _pair(critic="quadratic")
    _fill(ref)
    _fill(team)
    levels = team.init_critics_from_data(0.8)
    assert levels == ref.init_critics_from_data(0.8) and len(set(levels)) == N
    for params in (team.loss.qvalue_network_params, team.loss.target_qvalue_network_params):
        bias = params.flatten_keys()["module.value_head.bias"]                 # [twin Q, follower, 1]
        torch.testing.assert_close(bias[..., 0], torch.tensor([levels, levels]))
    _assert_same_state(ref.state_dict(), team.state_dict(), atol=0.0)


def test_shipped_followers_act_the_same_from_the_team():
    state = load_checkpoint(shipped_followers_path(), "followers")
    listed = load_follower_policy(shipped_followers_path())
    team = BatchedFollowerTeam(N, state["obs_dim"], hidden=state["hidden"], buffer_size=1)
    team.load_actor_states(state["actors"])
    assert isinstance(team.policy, TeamPolicy)
    td = make_formation_env(num_envs=64, leader_policy=PursuitLeader(), seed=3).rollout(20, break_when_any_done=False)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a_list = listed(td.clone())["followers", "action"]
        a_team = team.policy(td.clone())["followers", "action"]
    assert a_list.abs().max() > 1e-2
    torch.testing.assert_close(a_team, a_list, rtol=1e-5, atol=1e-6)
    for mine, shipped in zip(team.actor_states(), state["actors"]):
        assert mine.keys() == shipped.keys() and all(torch.equal(mine[k], shipped[k]) for k in mine)


def test_a_checkpoint_of_another_shape_names_the_entry():
    ref = FollowerTeam(N, OBS, hidden=16, buffer_size=1)
    team = BatchedFollowerTeam(N, OBS, hidden=32, buffer_size=1)
    with pytest.raises(ValueError, match="has shape .* per follower.*hidden"):
        team.load_state_dict(ref.state_dict())
    with pytest.raises(ValueError, match="3 followers"):
        team.load_state_dict({"agents": ref.state_dict()["agents"][:2]})
    with pytest.raises(ValueError, match="lacks"):
        BatchedFollowerTeam(N, OBS, hidden=16, buffer_size=1, critic="quadratic").load_state_dict(ref.state_dict())
    shipped = load_checkpoint(shipped_followers_path(), "followers")
    with pytest.raises(ValueError, match="policy file.*load_actor_states"):
        team.load_state_dict(shipped)


SMOKE = FollowerSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=2, max_frames=128, max_minutes=0.0,
                          batch_size=16, buffer_size=4096, eval_every_frames=128, eval_episodes=4, hidden=16,
                          critic_warmup_updates=2)


def test_trainer_default_is_the_team_and_the_list_stays_behind_a_field(tmp_path):
    assert FollowerSACConfig().learner == "team"
    team = FollowerTrainer(tmp_path / "t", SMOKE, seed=0, progress=False, leader_policy=PursuitLeader())
    listed = FollowerTrainer(tmp_path / "l", SMOKE.replace(learner="list"), seed=0, progress=False,
                             leader_policy=PursuitLeader())
    assert isinstance(team.team, BatchedFollowerTeam) and type(listed.team) is FollowerTeam
    out = team.run()
    assert out["updates"] == 2 * 128 // 32 and all(len(rb) == 128 for rb in team.team.buffers)
    policy = load_follower_policy(tmp_path / "t" / "best.pt")
    assert len(policy.actors) == N and policy.env_config == team.env_cfg.to_dict()


def test_an_old_list_run_folder_resumes_into_the_team(tmp_path):
    run = tmp_path / "run"
    FollowerTrainer(run, SMOKE.replace(learner="list", keep_buffer=True), seed=0, progress=False,
                    leader_policy=PursuitLeader()).run()
    config = json.loads((run / "config.json").read_text())
    del config["train"]["learner"]                                   # as written before the field existed
    (run / "config.json").write_text(json.dumps(config))
    saved = trainer_state(run)["learner"]
    resumed = FollowerTrainer(run, resume=True, progress=False, leader_policy=PursuitLeader())
    assert isinstance(resumed.team, BatchedFollowerTeam) and resumed.frames == 128
    _assert_same_state(saved, resumed.team.state_dict(), atol=0.0)
    resumed.extend_budget(max_frames=192)
    assert resumed.run()["frames"] == 192


def test_stacked_linear_is_one_linear_layer_per_agent():
    from hhypidrl.agents.stacked import StackedLinear
    torch.manual_seed(0)
    layer = StackedLinear(5, 4, n_agents=3)
    x = torch.randn(2, 7, 3, 5)
    y = layer(x)
    assert y.shape == (2, 7, 3, 4)
    for i in range(3):
        expected = torch.nn.functional.linear(x[..., i, :], layer.weight[i], layer.bias[i])
        torch.testing.assert_close(y[..., i, :], expected)
    assert layer.weight.abs().max() <= 5 ** -0.5                      # nn.Linear's init bound 1/sqrt(fan_in)
    with pytest.raises(ValueError, match="3 agents"):
        layer(torch.randn(7, 2, 5))
