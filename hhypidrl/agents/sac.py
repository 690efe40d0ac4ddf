"""SAC built from TorchRL parts: TanhNormal ``ProbabilisticActor``, twin Q-nets, ``SACLoss``
(TD(0) target) and ``SoftUpdate``. The networks sit in :class:`~._modules.TensorOutModule`, a
``TensorDictModule`` without a slow per-output path of tensordict 0.14 (docs/performance.md).

Two critic forms: ``"mlp"`` (an MLP on ``[s, a]``, the paper's) and ``"quadratic"``
(:class:`QuadraticAdvantageQ`, ``Q = V(s) + g(s)ᵀa − ½ aᵀP(s)a``, for residuals whose effect on
the value is small against its variation across states: docs/followers.md)."""
from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import partial

import torch
from tensordict.nn import NormalParamExtractor
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from ._modules import TensorOutModule
from .stacked import StackedLinear, stacked_layers


class BehaviourCloning:
    """TD3+BC's regulariser for a fine-tune: ``weight`` times the mean squared distance between the deterministic
    actions (``tanh`` of the Gaussian's ``loc``, what the actor does at evaluation) of the live ``actor`` and a
    frozen copy of ``reference`` on a batch's observations. Added to the actor loss, it keeps the policy at its start
    wherever the critic's gradient is weak, and lets it move where the critic insists. ``override`` (observation
    ``[B, D]`` -> where ``[B]``, action ``[B, 2]``), if given, replaces the reference's action where it says: a
    scripted rule distilled into the policy (:class:`hhypidrl.agents.escape.EdgeEscape`'s)."""

    def __init__(self, actor: ProbabilisticActor, reference: ProbabilisticActor, weight: float, override=None):
        self.net, self.weight, self.override = actor.module[0], weight, override
        self.reference = copy.deepcopy(reference.module[0]).requires_grad_(False)

    def __call__(self, batch) -> torch.Tensor:
        obs = batch.select(*self.net.in_keys)
        with torch.no_grad():
            target = torch.tanh(self.reference(obs.clone(False))["loc"])
            if self.override is not None:
                on, action = self.override(obs.get(self.net.in_keys[0]))
                target = torch.where(on.unsqueeze(-1), action.to(target), target)
        return self.weight * (torch.tanh(self.net(obs.clone(False))["loc"]) - target).square().sum(-1).mean()


@dataclass
class SACAgent:
    """The parts of one SAC learner. ``actor`` acts; ``loss`` owns every parameter and target; ``bc``, if set,
    adds :class:`BehaviourCloning`'s term to the actor loss."""

    actor: ProbabilisticActor
    qvalue: TensorOutModule
    loss: SACLoss
    target_updater: SoftUpdate
    optim_actor: torch.optim.Optimizer
    optim_critic: torch.optim.Optimizer
    optim_alpha: torch.optim.Optimizer | None
    bc: BehaviourCloning | None = None

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        opts = {"actor": self.optim_actor, "critic": self.optim_critic}
        if self.optim_alpha is not None:
            opts["alpha"] = self.optim_alpha
        return opts

    def update(self, batch, *, critic_only: bool = False) -> dict[str, torch.Tensor]:
        """One gradient step of actor, critics (and alpha), then the soft target update.

        ``critic_only`` steps the critics alone (critic warm-up: the policy stays as it is).
        Writes ``"td_error"`` into ``batch`` (for prioritised replay) and returns the detached
        scalar losses (tensors, so no device sync happens here).
        """
        out = self.loss(batch)
        opts = {"critic": self.optim_critic} if critic_only else self.optimizers()
        total = out["loss_qvalue"]
        if not critic_only:
            if self.bc is not None:
                out.set("loss_bc", self.bc(batch))
                total = total + out["loss_bc"]
            total = total + out["loss_actor"]
            if self.optim_alpha is not None:
                total = total + out["loss_alpha"]
        for opt in self.optimizers().values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in opts.values():
            opt.step()
        self.target_updater.step()
        return {k: v.detach() for k, v in out.items() if v.numel() == 1}

    def set_critic_bias(self, value: float) -> None:
        """Set the value bias of both Q-nets and their targets to ``value`` (:func:`set_critic_bias`)."""
        set_critic_bias(self.loss, value)

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(),
                **{f"optim_{k}": o.state_dict() for k, o in self.optimizers().items()}}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        for k, o in self.optimizers().items():
            o.load_state_dict(state[f"optim_{k}"])


@torch.no_grad()
def set_critic_bias(loss: SACLoss, value) -> None:
    """Set the value bias of both Q-nets of ``loss`` and their targets to ``value`` (e.g. the discounted
    mean reward), so the critics start at the right level instead of climbing to it slowly.

    That is the last layer's bias of an MLP critic, ``value_head``'s of a quadratic one; ``value`` is a
    number or a tensor that broadcasts to that bias without its twin-Q dimension (``[N, 1]`` for ``N``
    stacked critics)."""
    for params in (loss.qvalue_network_params, loss.target_qvalue_network_params):
        flat = params.flatten_keys()
        biases = [k for k in flat.keys() if k.endswith("bias")]
        bias = flat[next((k for k in biases if k.endswith("value_head.bias")), biases[-1])]
        bias.copy_(torch.as_tensor(value, dtype=bias.dtype, device=bias.device).expand_as(bias))


CRITICS = ("mlp", "quadratic")


class QuadraticAdvantageQ(nn.Module):
    """``Q(s, a) = V(s) + g(s)ᵀa − ½ aᵀ L(s) L(s)ᵀ a`` from one MLP on ``s`` (NAF's form, centred at 0).

    ``V(s) = Q(s, 0)`` is the value of no residual, ``g(s) = ∂Q/∂a`` at ``a = 0`` is read off the net
    directly and ``L`` is lower triangular, so the advantage is concave in ``a``. The state's value and
    the action's effect have their own outputs: a value that varies a lot across states cannot drown
    the small action dependence in one shared output, as it can in an MLP on ``[s, a]``.

    With ``n_agents``: that many independent ones over the agent dimension -2 (:class:`~.stacked.StackedLinear`).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, device=None, n_agents: int | None = None):
        super().__init__()
        self.act_dim = act_dim
        self.trunk = MLP(in_features=obs_dim, out_features=hidden, num_cells=[hidden], activation_class=nn.ReLU,
                         activate_last_layer=True, device=device, **stacked_layers(n_agents))
        head = nn.Linear if n_agents is None else partial(StackedLinear, n_agents=n_agents)
        self.value_head = head(hidden, 1, device=device)
        self.gain_head = head(hidden, act_dim, device=device)
        self.curvature_head = head(hidden, act_dim * act_dim, device=device)
        tril = torch.ones(act_dim, act_dim, device=device).tril()
        self.register_buffer("tril", tril if n_agents is None else tril.expand(n_agents, act_dim, act_dim).clone())

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        h = self.trunk(obs)
        lower = self.curvature_head(h).unflatten(-1, (self.act_dim, self.act_dim)) * self.tril
        lta = (lower * action.unsqueeze(-1)).sum(-2)
        return (self.value_head(h) + (self.gain_head(h) * action).sum(-1, keepdim=True)
                - 0.5 * lta.square().sum(-1, keepdim=True))


def make_critic(obs_dim: int, act_dim: int, hidden: int = 256, *, critic: str = "mlp", obs_key="observation",
                n_agents: int | None = None, device=None) -> TensorOutModule:
    """One Q-net ``(s, a) -> "state_action_value"``, ``critic`` one of :data:`CRITICS`; with ``n_agents``,
    that many independent ones stacked over dimension -2 (``[*, N, obs]``, ``[*, N, act]`` -> ``[*, N, 1]``)."""
    if critic == "mlp":
        net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=[hidden, hidden],
                  activation_class=nn.ReLU, device=device, **stacked_layers(n_agents))
    elif critic == "quadratic":
        net = QuadraticAdvantageQ(obs_dim, act_dim, hidden, device=device, n_agents=n_agents)
    else:
        raise ValueError(f"critic must be one of {CRITICS}, got {critic!r}")
    return TensorOutModule(net, in_keys=[obs_key, "action"], out_keys=["state_action_value"])


def make_actor(obs_dim: int, act_dim: int, hidden: int = 256, *, obs_key="observation", action_key="action",
               n_agents: int | None = None, device=None) -> ProbabilisticActor:
    """Gaussian policy squashed by tanh to ``[-1, 1]^act_dim``; MLP 2 x ``hidden`` ReLU. With ``n_agents``,
    that many independent actors stacked over dimension -2 (``[*, N, obs]`` -> ``[*, N, act_dim]``)."""
    net = nn.Sequential(MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=[hidden, hidden],
                            activation_class=nn.ReLU, device=device, **stacked_layers(n_agents)),
                        NormalParamExtractor())
    shape = (act_dim,) if n_agents is None else (n_agents, act_dim)
    spec = Bounded(low=-1.0, high=1.0, shape=shape, device=device)
    return ProbabilisticActor(TensorOutModule(net, in_keys=[obs_key], out_keys=["loc", "scale"]),
                              in_keys=["loc", "scale"], out_keys=[action_key], spec=spec,
                              distribution_class=TanhNormal, distribution_kwargs={"low": -1.0, "high": 1.0},
                              return_log_prob=False)


def make_sac_agent(obs_dim: int, act_dim: int, *, hidden: int = 256, gamma: float = 0.99, tau: float = 0.005,
                   actor_lr: float = 1e-3, critic_lr: float = 1e-3, alpha: float = 1.0, learn_alpha: bool = True,
                   alpha_lr: float = 3e-4, target_entropy: float | str = "auto", obs_key="observation",
                   critic: str = "mlp", loss_cls: type[SACLoss] = SACLoss, device=None) -> SACAgent:
    """SAC with its own optimiser per part (the paper gives actor and critic separate rates).

    ``critic`` is one of :data:`CRITICS`; ``loss_cls`` is ``SACLoss`` or a subclass (e.g.
    :class:`~hhypidrl.agents.per.CriticWeightedSACLoss`).
    """
    actor = make_actor(obs_dim, act_dim, hidden, obs_key=obs_key, device=device)
    qvalue = make_critic(obs_dim, act_dim, hidden, critic=critic, obs_key=obs_key, device=device)
    loss = loss_cls(actor, qvalue, num_qvalue_nets=2, alpha_init=alpha, fixed_alpha=not learn_alpha,
                   target_entropy=target_entropy, action_spec=actor.spec, loss_function="l2")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    updater = SoftUpdate(loss, tau=tau)
    optim_actor = torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), lr=actor_lr)
    optim_critic = torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()), lr=critic_lr)
    optim_alpha = torch.optim.Adam([loss.log_alpha], lr=alpha_lr) if learn_alpha else None
    return SACAgent(actor, qvalue, loss, updater, optim_actor, optim_critic, optim_alpha)
