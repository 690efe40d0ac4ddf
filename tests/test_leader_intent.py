"""Leader intent in the feed-forward (issue 12): FF alone holds followers spawned on their slots."""
import math

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from hhypidrl.config import ControlConfig, FollowerConfig, FormationConfig, FormationEnvConfig
from hhypidrl.control import feedforward_intent, feedforward_terms, hm_drl_command
from hhypidrl.envs import FormationEnv
from hhypidrl.formations import named_offsets

TRI = torch.tensor(named_offsets("triangle"))


class _Scripted(TensorDictModuleBase):
    """Leader action ``[B, 2]`` from a function of the step index (ignores the observation)."""

    def __init__(self, fn):
        super().__init__()
        self.fn, self.t = fn, 0
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, td):
        td.set("action", self.fn(self.t).expand(td.batch_size[0], 2).clone())
        self.t += 1
        return td


def _ff_only_worst_error(action_fn, ff_source, formation="triangle", steps=60, v0=0.0, phi0=0.0):
    """FF alone (kp = kd = 0, no residual), followers spawned on their slots, no speed limit in the way:
    the worst follower position error over ``steps`` steps."""
    control = ControlConfig(use_pd=False, use_rl=False, kp=0.0, kd=0.0, ff_source=ff_source)
    cfg = FormationEnvConfig(formation=FormationConfig(name=formation), control=control,
                             follower=FollowerConfig(max_speed=100.0))
    env = FormationEnv(cfg, batch_size=[1], leader_policy=_Scripted(action_fn))
    td = env.reset()
    td["leader_pose"] = torch.tensor([[10.0, 6.0, 0.3]])
    td["leader_target"] = torch.tensor([[19.5, 19.5]])
    td["leader_speed"], td["leader_steer"] = torch.tensor([[v0]]), torch.tensor([[phi0]])
    omega0 = v0 * math.tan(phi0) / cfg.leader.wheelbase
    td["leader_omega"] = torch.tensor([[omega0]])
    slots = TRI if formation == "triangle" else torch.tensor(named_offsets(formation))
    c, s = math.cos(0.3), math.sin(0.3)
    p = torch.tensor([10.0, 6.0]) + slots @ torch.tensor([[c, s], [-s, c]])
    td["followers", "position"] = p.unsqueeze(0)
    td["followers", "error"] = torch.zeros(1, slots.shape[0], 2)
    td["followers", "action"] = torch.zeros(1, slots.shape[0], 2)
    worst = 0.0
    for _ in range(steps):
        out = env.step(td)
        nxt = out["next"]
        assert not nxt["done"].any()
        worst = max(worst, nxt["followers", "position_error"].max().item())
        td = nxt.clone()
        td["followers", "action"] = torch.zeros(1, slots.shape[0], 2)
    return worst


@pytest.mark.parametrize("formation", ["triangle", "line"])
def test_intent_ff_holds_the_slots_in_a_steady_turn(formation):
    """Constant speed 2 m/s at constant steering 0.25 rad (radius 1.96 m, yaw rate 1.02 rad/s), 60 steps."""
    steer = torch.tensor([[0.0, 0.25 / (math.pi / 6)]])
    intent = _ff_only_worst_error(lambda t: steer, "intent", formation, v0=2.0, phi0=0.25)
    paper = _ff_only_worst_error(lambda t: steer, "backward", formation, v0=2.0, phi0=0.25)
    assert intent < 1e-3
    assert paper > 10 * intent                          # the backward-difference law drifts off the slots


def test_intent_ff_holds_the_slots_in_a_speed_ramp():
    """From rest at full acceleration to v_max (15 steps), steering swept by the rate limit and back."""
    def fn(t):
        return torch.tensor([[1.0 if t < 20 else -0.5, 1.0 if t < 12 else -0.6]])
    intent = _ff_only_worst_error(fn, "intent", steps=40)
    paper = _ff_only_worst_error(fn, "backward", steps=40)
    assert intent < 1e-3
    assert paper > 10 * intent


def test_intent_ff_is_the_paper_law_to_second_order():
    """``feedforward_intent`` = lin + tan + cen (c = 1/2) up to O((w dt)^3) at equal v, w and alpha = 0."""
    v, w, dt = torch.tensor([2.0]), torch.tensor([0.5]), 0.1
    exact = feedforward_intent(v, w, TRI, dt)
    terms = feedforward_terms(v, w, torch.zeros(1), TRI, dt, ControlConfig())
    approx = terms["lin"] + terms["tan"] + terms["cen"]
    err = (exact - approx).norm(dim=-1).max().item()
    bound = (w.item() * dt) ** 3 / 6 / dt * TRI.norm(dim=-1).max().item() * 1.01
    assert 0 < err <= bound


def test_intent_needs_the_leader_step():
    kw = dict(error=torch.zeros(1, 3, 2), error_rate=torch.zeros(1, 3, 2), leader_theta=torch.zeros(1),
              leader_v=torch.ones(1), omega=torch.zeros(1), alpha=torch.zeros(1), offsets=TRI,
              action=torch.zeros(1, 3, 2), dt=0.1, follower=FollowerConfig())
    with pytest.raises(ValueError, match="ff_source = 'intent' needs leader_v_next"):
        hm_drl_command(control=ControlConfig(ff_source="intent"), **kw)
    out = hm_drl_command(control=ControlConfig(ff_source="intent", use_pd=False, use_rl=False),
                         leader_v_next=torch.tensor([1.5]), omega_next=torch.zeros(1), **kw)
    torch.testing.assert_close(out["v_ff"], torch.tensor([[[1.5, 0.0]] * 3]))
