"""Action repeat for the residual: the ResidualHold transform, decision transitions, their TD target."""
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from hhypidrl.agents.followers import FollowerTeam, follower_view, load_follower_policy
from hhypidrl.agents.hold import decision_transitions
from hhypidrl.agents.sac import make_sac_agent
from hhypidrl.agents.scripted import PursuitLeader
from hhypidrl.config import ControlConfig, FormationEnvConfig
from hhypidrl.config.follower_sac import FollowerSACConfig
from hhypidrl.envs.factory import make_formation_env
from hhypidrl.training.followers import FollowerTrainer
from hhypidrl.transforms import ResidualHold, held_action


def _env(hold, num_envs=3, seed=0):
    cfg = FormationEnvConfig(control=ControlConfig(residual_hold=hold))
    return make_formation_env(cfg, num_envs=num_envs, leader_policy=PursuitLeader(), seed=seed)


class Scripted:
    """Plays ``actions [T, B, N, 2]`` by time index, whatever the env makes of them."""

    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td.set(("followers", "action"), self.actions[self.t].clone())
        self.t += 1
        return td


def test_held_action_takes_the_proposal_on_decision_steps_only():
    proposed, held = torch.ones(4, 1, 2), torch.zeros(4, 1, 2)
    out = held_action(proposed, held, torch.tensor([[0], [1], [2], [3]]), period=2)
    assert out[:, 0, 0].tolist() == [1.0, 0.0, 1.0, 0.0]


def test_held_env_moves_like_the_paper_env_fed_the_held_sequence():
    steps, b = 10, 3
    proposals = torch.rand(steps, b, 3, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    executed = proposals[torch.arange(steps) // 3 * 3]              # new residual at t = 0, 3, 6, 9
    held = _env(3).rollout(steps, Scripted(proposals), break_when_any_done=False)
    paper = _env(1).rollout(steps, Scripted(executed), break_when_any_done=False)
    assert not held["next", "done"].any()
    assert torch.equal(held["followers", "action"], proposals.transpose(0, 1))     # the proposal is what is kept
    assert torch.equal(held["next", "followers", "held_action"], executed.transpose(0, 1))
    torch.testing.assert_close(held["next", "followers", "position"], paper["next", "followers", "position"],
                               rtol=0, atol=0)
    torch.testing.assert_close(held["next", "followers", "reward"], paper["next", "followers", "reward"],
                               rtol=0, atol=0)


def test_hold_transform_only_when_asked_and_specs_pass():
    assert not any(isinstance(t, ResidualHold) for t in _env(1).transform)
    no_rl = FormationEnvConfig(control=ControlConfig(residual_hold=3, use_rl=False))
    off = make_formation_env(no_rl, leader_policy=PursuitLeader())
    assert not any(isinstance(t, ResidualHold) for t in off.transform)
    env = _env(4)
    assert any(isinstance(t, ResidualHold) for t in env.transform)
    check_env_specs(env)


def test_every_episode_starts_with_a_fresh_decision():
    env = _env(4, num_envs=8)
    ro = env.rollout(150, break_when_any_done=False)
    fresh = ro["step_count"][..., 0] == 0
    assert fresh[:, 1:].any(), "no partial reset in 150 steps"
    executed = ro["next", "followers", "held_action"]
    assert torch.equal(executed[fresh], ro["followers", "action"][fresh])


def _seq(length, done_at=(), gamma_reward=1.0):
    obs = torch.arange(length, dtype=torch.float32).view(1, length, 1)
    done = torch.zeros(1, length, 1, dtype=torch.bool)
    done[0, list(done_at)] = True
    return TensorDict(observation=obs, action=10 * obs,
                      next=TensorDict(observation=obs + 1, reward=torch.full((1, length, 1), gamma_reward),
                                      done=done, terminated=done.clone(), batch_size=[1, length]),
                      batch_size=[1, length])


def test_decision_transitions_by_hand():
    seq = _seq(8, done_at=[4])
    step_count = torch.tensor([[0, 1, 2, 3, 4, 0, 1, 2]])        # the episode ends at 4, the next starts at 5
    out = decision_transitions(seq, step_count % 3 == 0, 3, gamma=0.5)
    assert out["observation"][:, 0].tolist() == [0, 3, 5]
    assert out["action"][:, 0].tolist() == [0, 30, 50]
    assert out["next", "observation"][:, 0].tolist() == [3, 5, 8]
    assert out["next", "reward"][:, 0].tolist() == [1.75, 1.5, 1.75]    # 1 + .5 + .25; cut by the end: 1 + .5
    assert out["steps_to_next_obs"][:, 0].tolist() == [3, 2, 3]
    assert out["next", "done"][:, 0].tolist() == [False, True, False]
    late = decision_transitions(seq[:, :7], step_count[:, :7] % 3 == 0, 3, gamma=0.5)
    assert late["observation"][:, 0].tolist() == [0, 3]                # the decision at 5 has not run its course


def test_team_joins_decisions_across_batches_once():
    env = _env(3, num_envs=4)
    ro = env.rollout(60, break_when_any_done=False)
    team = FollowerTeam(3, 20, hidden=8, batch_size=4, buffer_size=1000, gamma=0.8, hold=3,
                        terminal_key="collision")
    for t0 in range(0, 60, 4):
        team.extend(ro[:, t0:t0 + 4])
    whole = decision_transitions(follower_view(ro, 0, terminal_key="collision"),
                                 ro["step_count"][..., 0] % 3 == 0, 3, 0.8)
    stored = team.buffers[0][: len(team.buffers[0])]
    assert len(stored) == len(whole)
    def rows(td):
        return sorted(map(tuple, torch.cat((td["observation"], td["next", "reward"]), -1).tolist()))
    assert rows(stored) == rows(whole)
    level = team.init_critics_from_data(0.8)[0]                         # a sample's reward spans 3 steps
    assert abs(level - float(stored["next", "reward"].mean()) / (1 - 0.8 ** 3)) < 1e-3


def test_td_target_discounts_the_bootstrap_by_gamma_to_the_steps():
    agent = make_sac_agent(3, 2, hidden=8, gamma=0.8)
    z = torch.zeros(2, 1, dtype=torch.bool)
    nxt = TensorDict(observation=torch.zeros(2, 3), reward=torch.ones(2, 1), done=z, terminated=z.clone(),
                     batch_size=[2])
    td = TensorDict(observation=torch.zeros(2, 3), action=torch.zeros(2, 2), steps_to_next_obs=torch.tensor([[1], [3]]),
                    next=nxt, batch_size=[2])
    target = agent.loss.value_estimator.value_estimate(td, next_value=torch.full((2, 1), 10.0))
    torch.testing.assert_close(target[:, 0], torch.tensor([1 + 0.8 * 10, 1 + 0.8 ** 3 * 10]))


def test_smoke_train_with_hold(tmp_path):
    cfg = FollowerSACConfig(num_envs=4, frames_per_batch=32, updates_per_batch=2, max_frames=256, max_minutes=0.0,
                            batch_size=16, buffer_size=4096, eval_every_frames=128, eval_episodes=4, hidden=16,
                            critic_warmup_updates=2)
    env_cfg = FormationEnvConfig(control=ControlConfig(residual_hold=9))     # longer than a batch (8 steps)
    trainer = FollowerTrainer(tmp_path / "run", cfg, env_cfg, seed=0, progress=False, leader_policy=PursuitLeader())
    out = trainer.run()
    assert trainer.team.hold == 9
    assert all(len(rb) == 4 * 7 for rb in trainer.team.buffers)     # 64 steps per world: decisions 0, 9, ..., 54
    assert out["updates"] == 2 * (256 // 32 - 1)                    # the first batch completes no decision
    policy = load_follower_policy(tmp_path / "run" / "best.pt")
    assert policy.residual_control(ControlConfig()).residual_hold == 9
