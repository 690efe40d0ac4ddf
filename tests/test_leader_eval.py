import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from hhypidrl.config import LeaderConfig, WorldConfig
from hhypidrl.envs import make_leader_env
from hhypidrl.leader_eval import evaluate_leader, first_episode_mask, leader_episode_stats, straight_line_steps
from hhypidrl.rollouts import rollout_first_episodes
from hhypidrl.stats import mean_ci, proportion_ci, t_quantile


def test_first_episode_mask():
    done = torch.tensor([[False, True, False, True], [False, False, False, True], [True, False, False, False]])
    first, mask = first_episode_mask(done)
    assert first.tolist() == [1, 3, 0]
    assert mask.tolist() == [[True, True, False, False], [True] * 4, [True, False, False, False]]


def test_straight_line_bound_closed_form():
    r, w = LeaderConfig(), WorldConfig()
    # 0.5 m target radius; accelerating at 2 m/s^2 covers 2.25 m in 1.5 s, then 3 m/s
    d = torch.tensor([0.5, 1.5, 2.75, 11.75])
    steps = straight_line_steps(d, r, w)
    assert steps.tolist() == pytest.approx([0.0, 10 * math.sqrt(1.0), 15.0, 15.0 + 30.0])


def test_stats_intervals():
    m, h = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and h == pytest.approx(1.959964 * math.sqrt(5 / 3) / 2, rel=1e-5)
    p, lo, hi = proportion_ci(200, 200)
    assert p == 1.0 and hi == 1.0 and lo == pytest.approx(0.9812, abs=1e-3)   # Wilson at 200/200
    with pytest.raises(ValueError):
        proportion_ci(0, 0)


def test_student_t_interval_matches_tables():
    # two-sided 95 % critical values from printed t tables
    for df, q in ((1, 12.7062), (2, 4.3027), (3, 3.1824), (9, 2.2622), (30, 2.0423)):
        assert t_quantile(0.975, df) == pytest.approx(q, abs=1e-4)
    assert t_quantile(0.95, 2) == pytest.approx(2.9200, abs=1e-4)
    m, h = mean_ci([1.0, 2.0, 3.0], dist="t")
    assert m == 2.0 and h == pytest.approx(4.3027 * 1.0 / math.sqrt(3), abs=1e-4)
    with pytest.raises(ValueError, match="dist"):
        mean_ci([1.0, 2.0], dist="student")
    with pytest.raises(ValueError, match="df"):
        t_quantile(0.975, 0)


class GoStraight(torch.nn.Module):
    def forward(self, obs):
        return torch.stack([torch.ones_like(obs[..., 0]), (2 * obs[..., 7]).clamp(-1, 1)], -1)


def test_evaluate_leader_with_a_scripted_pursuit_policy():
    policy = TensorDictModule(GoStraight(), in_keys=["observation"], out_keys=["action"])
    summary, ro = evaluate_leader(policy, episodes=16, seed=0)
    assert summary["episodes"] == 16 and ro.shape[0] == 16 and ro.shape[1] < 300   # stopped early
    assert ro["next", "done"].any(1).all()
    assert summary["success_rate"] > 0.5                 # pursuit at full throttle mostly arrives
    assert summary["avg_steps_success"] >= summary["avg_straight_line_steps_success"]
    again, _ = evaluate_leader(policy, episodes=16, seed=0)
    assert again == summary                              # fixed seed -> identical episodes


def test_early_stopping_rollout_matches_the_full_horizon():
    policy = TensorDictModule(GoStraight(), in_keys=["observation"], out_keys=["action"])
    env = make_leader_env(num_envs=12, seed=5)
    full = env.rollout(300, policy, break_when_any_done=False, auto_reset=False, tensordict=env.reset())
    short = rollout_first_episodes(make_leader_env(num_envs=12, seed=5), policy, 300, chunk=20)
    a, b = leader_episode_stats(full), leader_episode_stats(short)
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_paired_difference_uses_the_same_episodes():
    from hhypidrl.follower_eval import paired_difference
    a = {"per_episode": {"avg_pos_err": [1.0, 2.0, 3.0, 4.0]}}
    b = {"per_episode": {"avg_pos_err": [0.5, 1.5, 2.5, 3.0]}}
    mean, half = paired_difference(a, b)
    diffs = torch.tensor([0.5, 0.5, 0.5, 1.0], dtype=torch.float64)
    assert mean == pytest.approx(0.625)
    assert half == pytest.approx(1.959963984540054 * float(diffs.std()) / 2.0)
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(a, {"per_episode": {"avg_pos_err": [1.0]}})


def test_welch_difference_hand_computed():
    """a = (1, 2, 3), b = (2, 4, 6): means 2 and 4, variances 1 and 4, se^2 = 1/3 + 4/3 = 5/3,
    df = (5/3)^2 / ((1/3)^2 / 2 + (4/3)^2 / 2) = 2.94 -> 2, t(0.975, 2) = 4.302653."""
    from hhypidrl.stats import welch_difference
    d, h = welch_difference([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert d == pytest.approx(-2.0) and h == pytest.approx(4.302653 * (5 / 3) ** 0.5, rel=1e-5)
    assert welch_difference([1.0, 1.0], [1.0, 1.0]) == (0.0, 0.0)
    with pytest.raises(ValueError, match="at least two"):
        welch_difference([1.0], [1.0, 2.0])


def _constant_leader(accel: float) -> TensorDictModule:
    """The acceleration command ``accel`` with the steering straight, every step."""
    def act(obs):
        return torch.stack([torch.full_like(obs[..., 0], accel), torch.zeros_like(obs[..., 0])], -1)
    return TensorDictModule(act, in_keys=["observation"], out_keys=["action"])


def test_episode_stats_tell_out_of_world_from_out_of_time():
    """Full throttle with the steering held straight leaves the world from every start heading (the world is 20 m
    across, 300 steps at up to 3 m/s cover 90 m), so every failure is out of the world, ending where the last pose
    lies outside; braking at rest forever reaches nothing and leaves nothing: every episode times out."""
    world = WorldConfig()
    _, ro = evaluate_leader(_constant_leader(1.0), episodes=32, seed=3)
    stats = leader_episode_stats(ro)
    failed = ~stats["success"]
    assert failed.any() and torch.equal(stats["left_world"], failed)
    last = ro["next", "pose"][torch.arange(32), stats["steps"].long() - 1]
    outside = (last[:, 0] < 0) | (last[:, 0] > world.width) | (last[:, 1] < 0) | (last[:, 1] > world.height)
    assert torch.equal(outside, failed) and (stats["steps"][failed] < world.max_steps).all()
    _, ro = evaluate_leader(_constant_leader(-1.0), episodes=8, seed=3)
    stats = leader_episode_stats(ro)
    assert not stats["success"].any() and not stats["left_world"].any()
    assert (stats["steps"] == world.max_steps).all()


def test_outside_world_counts_the_edges_as_inside():
    from hhypidrl.geometry import outside_world
    x = torch.tensor([0.0, 20.0, -1e-3, 20.001, 10.0, 10.0])
    y = torch.tensor([0.0, 20.0, 5.0, 5.0, -1e-3, 20.001])
    assert outside_world(x, y, 20.0, 20.0).tolist() == [False, False, True, True, True, True]
