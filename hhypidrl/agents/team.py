"""The follower learners of :class:`~.followers.FollowerTeam` stacked over a follower dimension and
stepped in one batched update.

Each follower keeps its own networks, temperature ``alpha_i`` (toward its own target entropy),
Adam moments and prioritised buffer; only the arithmetic is batched. Sampled minibatches of the ``N``
buffers are stacked into one ``[B, N]`` tensordict; the actor and the critics are the list's networks
stacked (TorchRL ``MLP`` networks of :class:`~.stacked.StackedLinear` layers, parameters ``[N, ...]``), so one
``SACLoss`` forward and one backward serve all followers, and one ``SoftUpdate`` moves all targets. The
TD error ``[B, N]`` goes back to each follower's buffer as its priorities.

What ``SACLoss`` cannot carry: a temperature per agent. Its ``_alpha`` multiplies a log-prob of shape
``[B, N]`` in the actor loss and one of shape ``[B, N, 1]`` in the value target, so no single alpha
tensor of ``N`` values broadcasts right in both. :class:`TeamSACLoss` therefore holds ``log_alpha``
and the target entropy as ``[N]`` tensors, serves ``_alpha`` as ``[N, 1]`` (the value target's
shape) and restates the ten-line actor loss with ``alpha [N]``; it also reduces every loss over the
batch *per follower* (``[B, N] -> [N]``, IS-weighted like ``SACLoss``: ``sum(w l) / sum(w)``), so the
sum over followers has exactly each follower's own gradient, as if it were stepped alone.

Adam is elementwise, so one Adam over the stacked parameters is ``N`` independent Adams. The
learner reads and writes :class:`~.followers.FollowerTeam`'s checkpoint format (one SAC state per
follower), so run folders of either learner load into the other.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SoftUpdate, ValueEstimators
from torchrl.objectives.sac import compute_rsample_log_prob

from .followers import FollowerBuffers, FollowerPolicy, scale_last_layer
from .per import BetaSchedule, CriticWeightedSACLoss
from .sac import make_actor, make_critic, set_critic_bias

ACT_DIM = 2


class TeamSACLoss(CriticWeightedSACLoss):
    """:class:`~.per.CriticWeightedSACLoss` on ``[B, N]`` data with one temperature per agent; every loss
    comes out per agent, ``[N]`` (see the module docstring for why these three overrides)."""

    def __init__(self, actor, qvalue, *, n_agents: int, alpha_init: float, target_entropy: float):
        super().__init__(actor, qvalue, num_qvalue_nets=2, alpha_init=alpha_init, fixed_alpha=False,
                         target_entropy=target_entropy, action_spec=actor.spec, loss_function="l2")
        device = self.log_alpha.device
        self.log_alpha = nn.Parameter(torch.full((n_agents,), math.log(alpha_init), device=device))
        delattr(self, "_target_entropy")                # the lazy scalar, replaced by one value per agent
        self.register_buffer("_target_entropy", torch.full((n_agents,), float(target_entropy), device=device))

    @property
    def _alpha(self) -> torch.Tensor:
        with torch.no_grad():
            return self.log_alpha.exp().unsqueeze(-1)

    def _reduce_loss(self, loss, tensordict=None, *, mask=None, reduction=None, weights=None):
        if weights is None:
            return loss.mean(0)
        return (loss * weights).sum(0) / weights.sum(0)

    def actor_loss(self, tensordict: TensorDictBase):
        with set_exploration_type(ExplorationType.RANDOM), \
                self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            action, log_prob = compute_rsample_log_prob(self.actor_network.get_dist(tensordict))
        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        td_q.set(self.tensor_keys.action, action)
        td_q = self._vmap_qnetworkN0(td_q, self._cached_detached_qvalue_params)
        min_q = td_q.get(self.tensor_keys.state_action_value).min(0)[0].squeeze(-1)
        return self._reduce_loss(self._alpha.squeeze(-1) * log_prob - min_q), {"log_prob": log_prob.detach()}


class TeamPolicy(FollowerPolicy):
    """Joint acting module of the stacked actor: one call maps ``(group, "observation") [*, N, obs]`` to the
    residuals of all followers."""

    def __init__(self, actor: ProbabilisticActor, group: str = "followers", env_config: dict | None = None):
        super().__init__([actor], group, env_config)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get((self.group, "observation"))
        out = self.actors[0](TensorDict(observation=obs, batch_size=obs.shape[:-2]))
        tensordict.set((self.group, "action"), out.get("action"))
        return tensordict


class BatchedFollowerTeam(FollowerBuffers):
    """:class:`~.followers.FollowerTeam`'s ``N`` learners and buffers, updated in one batched step.

    Same arguments, same ``update``/``extend``/``init_critics_from_data``/``state_dict`` as the list.
    """

    def __init__(self, n_followers: int, obs_dim: int, *, hidden: int = 256, gamma: float = 0.99,
                 tau: float = 0.005, actor_lr: float = 3e-5, critic_lr: float = 3e-4, alpha_lr: float = 3e-4,
                 alpha_init: float = 1.0, target_entropy: float = -1.5, batch_size: int = 128,
                 buffer_size: int = 800_000, per_alpha: float = 0.6, beta: BetaSchedule | None = None,
                 per_eps: float = 1e-6, actor_init_scale: float = 1.0, critic: str = "mlp", hold: int = 1,
                 terminal_key=None, device=None):
        super().__init__(n_followers, obs_dim, gamma=gamma, batch_size=batch_size, buffer_size=buffer_size,
                         per_alpha=per_alpha, beta=beta, per_eps=per_eps, hold=hold, terminal_key=terminal_key,
                         device=device)
        self.actor = make_actor(obs_dim, ACT_DIM, hidden, n_agents=n_followers, device=device)
        qvalue = make_critic(obs_dim, ACT_DIM, hidden, critic=critic, n_agents=n_followers, device=device)
        self.loss = TeamSACLoss(self.actor, qvalue, n_agents=n_followers, alpha_init=alpha_init,
                                target_entropy=target_entropy)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        self.target_updater = SoftUpdate(self.loss, tau=tau)
        self.optimizers = {"actor": _adam(self.loss.actor_network_params, actor_lr),
                           "critic": _adam(self.loss.qvalue_network_params, critic_lr),
                           "alpha": _adam([self.loss.log_alpha], alpha_lr)}
        if actor_init_scale != 1.0:
            scale_last_layer(self.actor, actor_init_scale)
        self.policy = TeamPolicy(self.actor)

    def update(self, step: int, *, critic_only: bool = False) -> list[dict[str, torch.Tensor]]:
        """One optimisation step of every follower, on one prioritised minibatch of each; then each
        buffer's priorities are refreshed from its follower's TD errors."""
        batches = []
        for rb in self.buffers:
            self.beta.apply(rb, step)
            batches.append(rb.sample())
        out = self.learn(batches, critic_only=critic_only)
        for rb, batch in zip(self.buffers, batches):
            rb.update_tensordict_priority(batch)
        return out

    def learn(self, batches: list[TensorDictBase], *, critic_only: bool = False) -> list[dict[str, torch.Tensor]]:
        """One batched gradient step on follower ``i``'s minibatch ``batches[i]`` (each ``[B]``), the soft
        target update, and ``"td_error"`` written into each ``batches[i]``. Returns each follower's
        detached losses and temperature (tensors: no device sync here)."""
        joint = torch.stack(batches, 1)
        out = self.loss(joint)
        total = out["loss_qvalue"]
        if not critic_only:
            total = total + out["loss_actor"] + out["loss_alpha"]
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.sum().backward()
        for name, opt in self.optimizers.items():
            if name == "critic" or not critic_only:
                opt.step()
        self.target_updater.step()
        td_error = joint.get("td_error")
        for i, batch in enumerate(batches):
            batch.set("td_error", td_error[:, i])
        per_agent = {k: out[k].detach().reshape(len(self)) for k in ("loss_actor", "loss_qvalue", "loss_alpha",
                                                                     "alpha")}
        return [{k: v[i] for k, v in per_agent.items()} for i in range(len(self))]

    def init_critics_from_data(self, gamma: float) -> list[float]:
        """Start each follower's critics at its :meth:`critic_levels`."""
        levels = self.critic_levels(gamma)
        set_critic_bias(self.loss, torch.tensor(levels).unsqueeze(-1))
        return levels

    def actor_states(self) -> list[dict[str, torch.Tensor]]:
        """Each follower's actor weights (on the CPU) in :func:`~.sac.make_actor`'s layout, as
        :func:`~.followers.load_follower_policy` reads them."""
        return unstack_state(self.actor.state_dict(), len(self), lambda key: 0)

    def load_actor_states(self, states: list[dict[str, torch.Tensor]]) -> None:
        """Set the actors from per-follower :func:`~.sac.make_actor` weights (e.g. a shipped follower file)."""
        self.actor.load_state_dict(stack_state(states, self.actor.state_dict(), lambda key: 0))

    def state_dict(self) -> dict:
        """:class:`~.followers.FollowerTeam`'s format: ``{"agents": [SACAgent.state_dict() of each follower]}``."""
        losses = unstack_state(self.loss.state_dict(), len(self), _loss_agent_dim)
        optims = {name: _unstack_optim(opt.state_dict(), len(self), _OPTIM_AGENT_DIM[name])
                  for name, opt in self.optimizers.items()}
        return {"agents": [{"loss": losses[i], **{f"optim_{n}": o[i] for n, o in optims.items()}}
                           for i in range(len(self))]}

    def load_state_dict(self, state: dict) -> None:
        """Load :meth:`state_dict`'s format, which is also what a :class:`~.followers.FollowerTeam` saves."""
        agents = state.get("agents") if isinstance(state, dict) else None
        if agents is None and isinstance(state, dict) and "actors" in state:
            raise ValueError("this is a follower policy file (actors only: best.pt, hhypidrl/assets/followers_*.pt), "
                             "not a learner state (last.pt's 'learner'): act with load_follower_policy(path), or "
                             "set a learner's actors with BatchedFollowerTeam.load_actor_states(state['actors'])")
        if not agents or len(agents) != len(self):
            raise ValueError(f"expected a follower learner state with {len(self)} followers "
                             f"({{'agents': [...]}}, as FollowerTeam and BatchedFollowerTeam save), got "
                             f"{len(agents) if agents else 'none'}")
        self.loss.load_state_dict(stack_state([a["loss"] for a in agents], self.loss.state_dict(), _loss_agent_dim))
        for name, opt in self.optimizers.items():
            opt.load_state_dict(_stack_optim([a[f"optim_{name}"] for a in agents], opt.state_dict(),
                                             _OPTIM_AGENT_DIM[name]))


_OPTIM_AGENT_DIM = {"actor": 0, "critic": 1, "alpha": 0}


def _loss_agent_dim(key: str) -> int:
    """Where the follower dimension sits in a stacked loss entry: after the twin-Q dimension for critics."""
    return 1 if key.startswith(("qvalue_network_params.", "target_qvalue_network_params.")) else 0


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with its fused kernel (CPU and CUDA) over a loss's parameter tensordict (or a list), in the order
    the list's optimisers hold them: the same arithmetic as the list's per-follower ``Adam`` to float rounding."""
    tensors = list(params.flatten_keys().values()) if isinstance(params, TensorDictBase) else params
    return torch.optim.Adam(tensors, lr=lr, fused=True)


def stack_state(states: list[dict], like: dict, agent_dim) -> dict:
    """Per-follower state dicts -> one stacked state dict with ``like``'s keys and shapes.

    0-d entries (the discount, ``alpha_init``) are the same for every follower and taken from follower 0;
    every other entry gets the follower dimension at ``agent_dim(key)``. A checkpoint of another shape
    raises a ``ValueError`` that names the entry.
    """
    out = {}
    for key, ref in like.items():
        missing = [i for i, s in enumerate(states) if key not in s]
        if missing:
            raise ValueError(f"follower checkpoint lacks {key!r} (follower {missing[0]}): it was not saved by a "
                             f"follower learner of this critic form")
        values = [s[key].to(ref.device) for s in states]
        value = values[0] if ref.ndim == 0 else torch.stack(values, agent_dim(key))
        if value.shape != ref.shape:
            raise ValueError(f"follower checkpoint entry {key!r} has shape {tuple(values[0].shape)} per follower, "
                             f"this learner needs {tuple(ref.shape)} for {len(states)} followers (other hidden "
                             f"width, observation size or number of followers?)")
        out[key] = value
    return out


def unstack_state(state: dict, n: int, agent_dim) -> list[dict]:
    """The inverse of :func:`stack_state`: one state dict per follower, on the CPU."""
    out = [{} for _ in range(n)]
    for key, value in state.items():
        value = value.detach().cpu()
        for i in range(n):
            out[i][key] = value.clone() if value.ndim == 0 else value.select(agent_dim(key), i).clone()
    return out


def _stack_optim(states: list[dict], like: dict, agent_dim: int) -> dict:
    """Per-follower Adam state dicts -> the stacked optimiser's (moments stacked, step counts shared)."""
    out = {"state": {}, "param_groups": [{**like["param_groups"][0], **{k: v for k, v in
                                                                        states[0]["param_groups"][0].items()
                                                                        if k != "params"}}]}
    for idx in states[0]["state"]:
        per = [s["state"][idx] for s in states]
        out["state"][idx] = {k: (per[0][k].clone() if k == "step" else torch.stack([p[k] for p in per], agent_dim))
                             for k in per[0]}
    return out


def _unstack_optim(state: dict, n: int, agent_dim: int) -> list[dict]:
    """The stacked Adam state dict -> one per follower, as a follower's own ``Adam`` saves it."""
    out = []
    for i in range(n):
        out.append({"param_groups": [dict(g) for g in state["param_groups"]],
                    "state": {idx: {k: (v.clone() if k == "step" else v.select(agent_dim, i).clone())
                                    for k, v in s.items()} for idx, s in state["state"].items()}})
    return out
