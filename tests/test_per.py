import torch
from tensordict import TensorDict

from hhypidrl.agents.per import BetaSchedule, CriticWeightedSACLoss, make_per_buffer, sample_and_update
from hhypidrl.agents.sac import make_sac_agent

N, OBS = 200, 3


def _data(hot):
    """Transitions with zero reward, except ``hot`` ones with reward 50: large TD errors."""
    g = torch.Generator().manual_seed(0)
    reward = torch.zeros(N, 1)
    reward[hot] = 50.0
    z = torch.zeros(N, 1, dtype=torch.bool)
    return TensorDict(observation=torch.randn(N, OBS, generator=g), action=torch.rand(N, 2, generator=g) * 2 - 1,
                      next=TensorDict(observation=torch.randn(N, OBS, generator=g), reward=reward, done=z,
                                      terminated=z.clone(), batch_size=[N]), batch_size=[N])


def _agent():
    torch.manual_seed(0)
    return make_sac_agent(OBS, 2, hidden=16, loss_cls=CriticWeightedSACLoss)


def test_high_td_transitions_are_sampled_more():
    hot = torch.arange(0, N, 20)                      # 10 of 200 = 5 %
    agent, rb = _agent(), make_per_buffer(N, 50)
    rb.extend(_data(hot))
    for _ in range(5):
        sample_and_update(rb, agent.update)
    full = rb[:]                                      # priorities of everything from a full pass
    agent.loss(full)
    rb.update_priority(torch.arange(N), full["td_error"])
    counts = torch.zeros(N)
    for _ in range(40):
        idx = rb.sample()["index"]
        counts.index_add_(0, idx, torch.ones(idx.numel()))
    share = counts[hot].sum() / counts.sum()
    assert share > 0.3, f"hot transitions got {share:.2%} of samples, uniform would give 5 %"
    w = rb.sample()
    assert w["priority_weight"].max() <= 1.0 + 1e-6
    assert w["priority_weight"][torch.isin(w["index"], hot)].mean() < w["priority_weight"].mean()


def test_weights_reach_the_critic_loss_only():
    agent = _agent()
    batch = _data(torch.arange(0, N, 20))[:64]
    ones, skew = batch.clone(), batch.clone()
    ones["priority_weight"] = torch.ones(64)
    skew["priority_weight"] = torch.linspace(0.01, 1.0, 64)
    torch.manual_seed(1)
    a = agent.loss(ones)
    torch.manual_seed(1)
    b = agent.loss(skew)
    assert not torch.allclose(a["loss_qvalue"], b["loss_qvalue"])
    assert torch.allclose(a["loss_actor"], b["loss_actor"]) and torch.allclose(a["loss_alpha"], b["loss_alpha"])
    torch.manual_seed(1)
    c = agent.loss(batch.clone())                     # no weights = all-ones weights
    assert torch.allclose(a["loss_qvalue"], c["loss_qvalue"])


def test_priority_is_critic_one_td_error():
    agent = _agent()
    batch = _data(torch.arange(0, N, 20))[:32].clone()
    torch.manual_seed(2)
    agent.loss(batch)
    loss = agent.loss
    torch.manual_seed(2)
    target = loss._compute_target_v2(batch.clone())
    q1 = loss._vmap_qnetworkN0(batch.select("observation", "action"), loss.qvalue_network_params)
    q1 = q1["state_action_value"].squeeze(-1)[0]
    assert torch.allclose(batch["td_error"], (q1 - target).abs(), atol=1e-5)


def test_beta_schedule():
    s = BetaSchedule(0.4, 1.0, 100)
    assert [s(0), s(50), s(100), s(1000)] == [0.4, 0.7, 1.0, 1.0]
    rb = make_per_buffer(10, 2)
    s.apply(rb, 50)
    assert rb.sampler.beta == 0.7


def test_critic_only_update_and_critic_bias():
    agent = _agent()
    batch = _data(torch.arange(0, N, 20))[:64]
    actor0 = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    q0 = agent.loss.qvalue_network_params.flatten_keys()["module.0.weight"].clone()
    agent.update(batch.clone(), critic_only=True)
    assert all(torch.equal(actor0[k], v) for k, v in agent.actor.state_dict().items())
    assert not torch.equal(q0, agent.loss.qvalue_network_params.flatten_keys()["module.0.weight"])
    agent.set_critic_bias(123.0)
    assert torch.all(agent.loss.qvalue_network_params.flatten_keys()["module.4.bias"] == 123.0)
    assert torch.all(agent.loss.target_qvalue_network_params.flatten_keys()["module.4.bias"] == 123.0)
