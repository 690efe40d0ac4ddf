"""The quadratic-advantage critic: its closed form, its place in SACLoss, and its config."""
import pytest
import torch
from tensordict import TensorDict

from hhypidrl.agents.sac import QuadraticAdvantageQ, make_critic, make_sac_agent
from hhypidrl.config import ConfigError
from hhypidrl.config.follower_sac import FollowerSACConfig


def _net():
    torch.manual_seed(0)
    return QuadraticAdvantageQ(obs_dim=5, act_dim=2, hidden=8)


def test_quadratic_q_is_value_plus_linear_minus_psd_form():
    net, s, a = _net(), torch.randn(7, 5), torch.rand(7, 2) * 2 - 1
    h = net.trunk(s)
    v, g, raw = net.value_head(h), net.gain_head(h), net.curvature_head(h).view(7, 2, 2)
    lower = torch.stack([torch.stack([raw[:, 0, 0], torch.zeros(7)], -1),
                         torch.stack([raw[:, 1, 0], raw[:, 1, 1]], -1)], -2)      # [[l00, 0], [l10, l11]]
    p = lower @ lower.transpose(-1, -2)
    expected = v[:, 0] + (g * a).sum(-1) - 0.5 * torch.einsum("bi,bij,bj->b", a, p, a)
    torch.testing.assert_close(net(s, a)[:, 0], expected)
    torch.testing.assert_close(net(s, torch.zeros(7, 2)), v)                        # Q(s, 0) = V(s)


def test_quadratic_q_gradient_at_zero_is_the_gain_and_it_is_concave():
    net, s = _net(), torch.randn(4, 5)
    a0 = torch.zeros(4, 2, requires_grad=True)
    grad = torch.autograd.grad(net(s, a0).sum(), a0)[0]
    torch.testing.assert_close(grad, net.gain_head(net.trunk(s)))
    hess = torch.autograd.functional.hessian(lambda a: net(s[:1], a.view(1, 2)).sum(), torch.zeros(2))
    assert torch.linalg.eigvalsh(hess).max() <= 1e-6                               # -L L^T: never convex
    with torch.no_grad():                                                            # upper triangle is unused
        net.curvature_head.weight[1].add_(3.0)
        net.curvature_head.bias[1].add_(3.0)
    hess2 = torch.autograd.functional.hessian(lambda a: net(s[:1], a.view(1, 2)).sum(), torch.zeros(2))
    torch.testing.assert_close(hess2, hess)


def test_quadratic_critic_trains_inside_sac_loss():
    torch.manual_seed(0)
    agent = make_sac_agent(3, 2, hidden=16, critic="quadratic")
    n, z = 64, torch.zeros(64, 1, dtype=torch.bool)
    batch = TensorDict(observation=torch.randn(n, 3), action=torch.rand(n, 2) * 2 - 1,
                       next=TensorDict(observation=torch.randn(n, 3), reward=torch.randn(n, 1), done=z,
                                       terminated=z.clone(), batch_size=[n]), batch_size=[n])
    before = agent.loss.qvalue_network_params.flatten_keys().clone()
    losses = [agent.update(batch.clone())["loss_qvalue"] for _ in range(30)]
    assert all(torch.isfinite(v) for v in losses) and losses[-1] < losses[0]
    after = agent.loss.qvalue_network_params.flatten_keys()
    assert all(not torch.equal(before[k], after[k]) for k in before.keys() if k.endswith("weight"))
    agent.set_critic_bias(40.0)                                  # only the value output moves to the level
    for params in (agent.loss.qvalue_network_params, agent.loss.target_qvalue_network_params):
        flat = params.flatten_keys()
        assert torch.all(flat["module.value_head.bias"] == 40.0)
        assert not torch.any(flat["module.gain_head.bias"] == 40.0)


def test_unknown_critic_is_refused_by_name():
    with pytest.raises(ValueError, match="critic must be one of"):
        make_critic(3, 2, critic="dueling")
    with pytest.raises(ConfigError, match="critic"):
        FollowerSACConfig(critic="dueling")
