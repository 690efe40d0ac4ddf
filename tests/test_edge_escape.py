"""The scripted edge escape (:mod:`hhypidrl.agents.escape`): where it acts and what it commands, on observations
built by hand from known poses."""
import math

import pytest
import torch
from tensordict import TensorDict

from hhypidrl.agents.escape import EdgeEscape, edge_escape_action, rollout_leaves_world, with_edge_escape
from hhypidrl.config import (ConfigError, EdgeEscapeConfig, FeasibilityConfig, FormationConfig, LeaderConfig,
                             LeaderEnvConfig, WorldConfig)
from hhypidrl.spawn import EDGE_NORMALS, nearest_edge

WORLD, ROBOT, CFG = WorldConfig(), LeaderConfig(), EdgeEscapeConfig()


def obs(x, y, theta, v, tx, ty, phi):
    """The normalised observation ``[1, 9]``: the paper's 8 values divided by their scales, then ``phi / phi_max``."""
    dx, dy = tx - x, ty - y
    psi = math.remainder(math.atan2(dy, dx) - theta, 2 * math.pi)
    raw = [x / 39, y / 39, theta / math.pi, v / 3.0, dx / 20, dy / 20, math.hypot(dx, dy) / math.hypot(20, 20),
           psi / math.pi, phi / ROBOT.max_steer]
    return torch.tensor([raw])


@pytest.mark.parametrize("case,on,action", [
    # at the left edge heading out, target behind and to the right of the heading: brake while steering right
    ((1.5, 10.0, math.pi, 0.0, 15.0, 11.0, 0.0), True, (-1.0, -1.0)),
    # the same mirrored: target behind on the left
    ((1.5, 10.0, math.pi, 0.0, 15.0, 9.0, 0.0), True, (-1.0, 1.0)),
    # at the bottom edge, at full lock, slower than cruise: accelerate gently
    ((10.0, 2.0, -math.pi / 2 + 0.5, 0.2, 12.0, 15.0, ROBOT.max_steer), True, (CFG.accel, 1.0)),
    # at cruise speed and full lock: hold the speed
    ((10.0, 2.0, -math.pi / 2 + 0.5, 0.45, 12.0, 15.0, ROBOT.max_steer), True, (0.0, 1.0)),
    # too far from the edge, heading inward, too fast, target ahead: the policy drives
    ((10.0, 10.0, math.pi, 0.0, 1.0, 12.0, 0.0), False, None),
    ((1.5, 10.0, 0.0, 0.0, 15.0, 11.0, 0.0), False, None),
    ((1.5, 10.0, math.pi, 1.0, 15.0, 11.0, 0.0), False, None),
    ((1.5, 10.0, math.pi, 0.0, 0.5, 18.0, 0.0), False, None),
])
def test_where_it_acts_and_what_it_commands(case, on, action):
    got_on, got = edge_escape_action(obs(*case), WORLD, ROBOT, CFG)
    assert bool(got_on[0]) == on
    if on:
        assert got[0].tolist() == pytest.approx(action, abs=1e-6)


def test_wrapper_replaces_the_action_only_where_it_acts():
    class Zero(torch.nn.Module):
        def forward(self, td):
            td.set("action", torch.full((td.shape[0], 2), 0.5))
            return td
    env_cfg = LeaderEnvConfig(feasibility=FeasibilityConfig(enabled=True, observe=True, follower_max_accel=3.0,
                                                            formation=FormationConfig(name="triangle")))
    o = torch.cat((obs(1.5, 10.0, math.pi, 0.0, 15.0, 11.0, 0.0), obs(10.0, 10.0, math.pi, 0.0, 1.0, 12.0, 0.0)))
    td = EdgeEscape(Zero(), env_cfg)(TensorDict({"observation": torch.cat((o, torch.zeros(2, 6)), -1)}, [2]))
    assert td["action"].tolist() == [[-1.0, -1.0], [0.5, 0.5]]
    with pytest.raises(ConfigError, match="EdgeEscape reads the steering angle from the observation"):
        EdgeEscape(Zero(), LeaderEnvConfig())


class Constant(torch.nn.Module):
    """A policy that always commands ``action``, whatever it observes."""

    def __init__(self, action):
        super().__init__()
        self.action = action

    def forward(self, td):
        td.set("action", torch.tensor([self.action]).expand(td.shape[0], 2).clone())
        return td


def test_rollout_leaves_the_world_at_the_closed_form_step():
    """Full throttle from rest, straight at the left edge 1 m away: ``v_k = a_max dt k`` (0.2 k m/s, below
    ``v_max`` for k <= 15), so ``x_k = 1 - dt sum v_i = 1 - 0.01 k (k + 1)``, first below 0 at k = 10 (x = -0.1;
    x_9 = +0.1). A target 0.7 m ahead on the way is reached (D < 0.5 m, at k = 6: x = 0.58) before the edge."""
    env_cfg = LeaderEnvConfig()
    policy = Constant((1.0, 0.0))
    o = torch.cat((obs(1.0, 10.0, math.pi, 0.0, 15.0, 10.0, 0.0), obs(1.0, 10.0, math.pi, 0.0, 0.3, 10.0, 0.0)))
    assert rollout_leaves_world(policy, o, env_cfg, horizon=10).tolist() == [True, False]
    assert rollout_leaves_world(policy, o, env_cfg, horizon=9).tolist() == [False, False]
    assert rollout_leaves_world(policy, o, env_cfg, horizon=300).tolist() == [True, False]
    # braking from rest never moves: nothing leaves, however long the rollout
    assert rollout_leaves_world(Constant((-1.0, 0.0)), o, env_cfg, horizon=300).tolist() == [False, False]


def test_predict_trigger_acts_where_the_policy_would_leave_the_world():
    """Trigger ``predict``, horizon 20, a policy that drives straight at full throttle: it acts at the left edge
    heading out with the target behind (out within ~11 steps under the limit), not 10 m from that edge (still
    inside after 20 steps: at most 0.02 * 210 = 4.2 m), not where it is too fast or the target is ahead — and it
    commands what the zone rule commands."""
    env_cfg = LeaderEnvConfig(feasibility=FeasibilityConfig(enabled=True, observe=True, follower_max_accel=3.0,
                                                            formation=FormationConfig(name="triangle")))
    cases = [(1.0, 10.0, math.pi, 0.0, 15.0, 11.0, 0.0), (10.0, 10.0, math.pi, 0.0, 15.0, 11.0, 0.0),
             (1.0, 10.0, math.pi, 1.0, 15.0, 11.0, 0.0), (1.0, 10.0, math.pi, 0.0, 0.3, 10.0, 0.0)]
    escape = EdgeEscape(Constant((1.0, 0.0)), env_cfg, EdgeEscapeConfig(trigger="predict", horizon=20))
    o = torch.cat([obs(*c) for c in cases])
    o = torch.cat((o, escape.features.features(o[:, 3] * ROBOT.max_speed, o[:, 8] * ROBOT.max_steer)), -1)
    assert escape.where(o).tolist() == [True, False, False, False]
    td = escape(TensorDict({"observation": o}, [4]))
    assert td["action"].tolist() == [[-1.0, -1.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    assert not EdgeEscape(Constant((1.0, 0.0)), env_cfg, EdgeEscapeConfig(trigger="predict", horizon=5)).where(o).any()


def test_nearest_edge_known_geometry():
    """Distances to the four edges of a 39 x 39 m region (and of its 2 m inset) and the outward normal of the nearest."""
    x, y = torch.tensor([1.5, 37.0, 20.0, 20.0]), torch.tensor([10.0, 20.0, 0.5, 38.0])
    near, side = nearest_edge(x, y, 39.0, 39.0)
    assert near.tolist() == pytest.approx([1.5, 2.0, 0.5, 1.0])
    assert EDGE_NORMALS[side].tolist() == pytest.approx([math.pi, 0.0, -math.pi / 2, math.pi / 2])
    near, _ = nearest_edge(x, y, 39.0, 39.0, margin=2.0)
    assert near.tolist() == pytest.approx([-0.5, 0.0, -1.5, -1.0])


def test_with_edge_escape_turns_the_axis_fallback_on_and_refuses_a_blind_leader():
    limit = FeasibilityConfig(enabled=True, observe=True, follower_max_accel=3.0,
                              formation=FormationConfig(name="triangle"))
    policy, feasibility = with_edge_escape(torch.nn.Identity(), WORLD, ROBOT, limit)
    assert isinstance(policy, EdgeEscape) and feasibility.accel_axis_fallback and not limit.accel_axis_fallback
    with pytest.raises(ConfigError, match="the edge escape needs a leader that observes an acceleration limit"):
        with_edge_escape(torch.nn.Identity(), WORLD, ROBOT, limit.replace(observe=False))


def test_bad_config():
    with pytest.raises(ConfigError, match=r"EdgeEscapeConfig.cruise_speed = 0.8 must be <= max_speed = 0.6"):
        EdgeEscapeConfig(cruise_speed=0.8)
    with pytest.raises(ConfigError, match=r"EdgeEscapeConfig.zone = -1.0 is outside the allowed range"):
        EdgeEscapeConfig(zone=-1.0)
    with pytest.raises(ConfigError, match=r"EdgeEscapeConfig.trigger must be one of"):
        EdgeEscapeConfig(trigger="near")
    with pytest.raises(ConfigError, match=r"EdgeEscapeConfig.horizon = 0 is outside the allowed range"):
        EdgeEscapeConfig(horizon=0)


def test_evaluate_followers_drives_the_formation_behind_the_escaped_leader():
    """``--leader-escape``: the formation env's leader is the shipped ``a_f = 3`` leader wrapped in the escape, with
    the limit's axis fallback on in the env config the run reports."""
    from _recipes import load_recipe
    out = load_recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", "line",
                                                  "--follower-accel", "3", "--leader-escape", "--episodes", "2",
                                                  "--device", "cpu"])
    assert out["leader_escape"] and out["config"]["feasibility"]["accel_axis_fallback"]
    assert out["config"]["feasibility"]["follower_max_accel"] == 3.0 and out["episodes"] == 2
    out = load_recipe("evaluate_followers").main(["--leader", "formation-aware", "--formation", "line",
                                                  "--follower-accel", "3", "--leader-escape", "predict",
                                                  "--episodes", "2", "--device", "cpu"])
    assert out["leader_escape"] == "predict" and out["config"]["feasibility"]["accel_axis_fallback"]


def test_the_predicted_rollout_is_the_env_s_own_motion():
    """The shipped ``a_f = 3`` triangle leader with its steering command mirrored (so that many starts end out of
    bounds), from 64 edge-facing starts: ``rollout_leaves_world`` over 120 steps says exactly which of them the env,
    run with the same policy under the same limit, ends out of bounds within those steps."""
    from hhypidrl.agents.leader import leader_checkpoint_path, load_leader_env_config, load_leader_policy
    from hhypidrl.envs import make_leader_env
    from hhypidrl.transforms import FeasibilityObservation, LeaderFeasibility
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    path = leader_checkpoint_path("formation-aware", None, "triangle", 3.0)
    leader, cfg = load_leader_policy(path), load_leader_env_config(path)

    def policy(td):
        td = leader(td)
        td.set("action", td["action"] * torch.tensor([1.0, -1.0]))
        return td
    cfg = cfg.replace(robot=cfg.robot.replace(edge_start_share=1.0))
    env = make_leader_env(cfg, num_envs=64, seed=7)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        start = td["observation"].clone()
        out = torch.zeros(64, dtype=torch.bool)
        done = torch.zeros(64, dtype=torch.bool)
        for _ in range(120):
            td = env.step(policy(td))
            nxt = td["next"]
            end = nxt["done"][:, 0] & ~done
            out |= end & ~nxt["reached"][:, 0] & nxt["terminated"][:, 0]
            done |= end
            td = td["next"] if done.all() else env.step_mdp(td)
            if done.all():
                break
    f = cfg.feasibility
    predicted = rollout_leaves_world(policy, start, cfg, 120, LeaderFeasibility(f, cfg.robot, cfg.world),
                                     FeasibilityObservation(f, cfg.robot, cfg.world))
    assert 4 <= int(out.sum()) <= 60
    assert predicted.tolist() == out.tolist()
