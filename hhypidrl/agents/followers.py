"""One independent SAC learner per follower, each with its own prioritised buffer (paper Algorithm 1).

Two learners with the same update: :class:`FollowerTeam` here, a list of ``N`` plain TorchRL ``SACLoss``
modules stepped one after the other, and :class:`~.team.BatchedFollowerTeam`, the same ``N`` learners
stacked over a follower dimension and stepped in one batched update (the default of the follower
recipe). Both keep each follower's own temperature (the paper learns one per agent toward entropy
-1.5) and its own prioritised buffer with per-follower priorities (:class:`FollowerBuffers`), and
both read and write the same checkpoint format (one SAC state per follower).
"""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from ..checkpoints import load_checkpoint
from ..transforms.follower import decision_steps
from .hold import decision_transitions
from .per import BetaSchedule, CriticWeightedSACLoss, make_per_buffer
from .sac import SACAgent, make_actor, make_sac_agent
from .stacked import StackedLinear

GROUP = "followers"
VIEW_KEYS = ("observation", "action")
NEXT_KEYS = ("observation", "reward", "done", "terminated")


def follower_view(batch: TensorDictBase, i: int, group: str = GROUP, terminal_key=None) -> TensorDictBase:
    """Follower ``i``'s transitions as a flat single-agent tensordict (``[*batch]`` from ``[*batch, N]``).

    With ``terminal_key`` (e.g. ``"collision"``, a root ``[*batch, 1]`` flag) only that flag marks a
    terminal state for the value target; other episode ends (the leader reaching its target or
    leaving the region) are then bootstrapped through like time limits.
    """
    view = batch.get(group)[..., i].select(*VIEW_KEYS)
    nxt = batch.get(("next", group))[..., i].select(*NEXT_KEYS)
    if terminal_key is not None:
        nxt.set("terminated", batch.get(("next", terminal_key)).clone())
    view.set("next", nxt)
    return view


class FollowerPolicy(TensorDictModuleBase):
    """Joint acting module: actor ``i`` maps ``(group, "observation")[..., i, :]`` to its action.

    ``env_config`` is the env config (as a dict) the actors were trained on, when known: a residual only
    means what it was trained to mean at that config's ``control.a_scaling`` and ``control.residual_hold``.
    """

    observation = "paper"            # the follower observation it acts on (make_formation_env's ``observation``)
    RESIDUAL_FIELDS = ("a_scaling", "residual_hold", "ff_source", "feedback", "law_accel", "brake_share", "brake_floor",
                       "kp", "kd", "preview_horizon", "preview_extrapolate", "preview_iters")

    def __init__(self, actors: list[nn.Module], group: str = GROUP, env_config: dict | None = None):
        super().__init__()
        self.actors = nn.ModuleList(actors)
        self.group = group
        self.env_config = env_config
        self.in_keys = [(group, "observation")]
        self.out_keys = [(group, "action")]

    def residual_fields(self) -> dict:
        """The trained values of the control fields that define what the residual means
        (:attr:`RESIDUAL_FIELDS`: its scale and how long each residual is held), where known."""
        trained = (self.env_config or {}).get("control", {})
        return {k: trained[k] for k in self.RESIDUAL_FIELDS if k in trained}

    def residual_control(self, control):
        """``control`` (a ``ControlConfig``) with :meth:`residual_fields` set as trained."""
        return control.replace(**self.residual_fields())

    def mismatch(self, env_cfg) -> str | None:
        """Why this residual cannot act in ``env_cfg`` (a ``FormationEnvConfig``), or ``None``
        (:func:`hhypidrl.follower_eval.residual_mismatch`: one actor per follower, so only formations of its N)."""
        from ..follower_eval import residual_mismatch
        return residual_mismatch(self.env_config, env_cfg)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get((self.group, "observation"))
        actions = [actor(TensorDict(observation=obs[..., i, :], batch_size=obs.shape[:-2]))["action"]
                   for i, actor in enumerate(self.actors)]
        tensordict.set((self.group, "action"), torch.stack(actions, -2))
        return tensordict


class FollowerBuffers:
    """``N`` prioritised buffers, one per follower, filled from formation batches: what both learners share.

    With ``hold > 1`` (the env's ``control.residual_hold``) a stored sample is one decision and its
    held steps (:func:`~.hold.decision_transitions`); the last ``hold - 1`` steps of each batch are
    kept to complete the decisions that straddle into the next one.
    """

    def __init__(self, n_followers: int, obs_dim: int, *, gamma: float, batch_size: int, buffer_size: int,
                 per_alpha: float, beta: BetaSchedule | None, per_eps: float, hold: int, terminal_key, device):
        if n_followers < 1:
            raise ValueError(f"{type(self).__name__} needs n_followers >= 1, got {n_followers}")
        if hold < 1:
            raise ValueError(f"{type(self).__name__} needs hold >= 1, got {hold}")
        self.obs_dim, self.hold, self.gamma, self._tail = obs_dim, hold, gamma, None
        self.beta = beta or BetaSchedule()
        self.terminal_key = terminal_key
        self.buffers = [make_per_buffer(buffer_size, batch_size, alpha=per_alpha, beta=self.beta.start,
                                        eps=per_eps, device=device) for _ in range(n_followers)]

    def extend(self, batch: TensorDictBase) -> None:
        """Store a ``[B, T]`` batch from the formation env (flat is fine without hold), one view per follower."""
        if self.hold == 1:
            flat = batch.reshape(-1)
            for i, rb in enumerate(self.buffers):
                rb.extend(follower_view(flat, i, terminal_key=self.terminal_key))
            return
        if batch.ndim != 2:
            raise ValueError(f"{type(self).__name__} with hold = {self.hold} needs [worlds, time] batches, "
                             f"got {batch.shape}")
        new_from = 0 if self._tail is None else self._tail.shape[1]
        seq = batch if self._tail is None else torch.cat((self._tail, batch), 1)
        decision = decision_steps(seq.get("step_count")[..., 0], self.hold)
        for i, rb in enumerate(self.buffers):
            view = follower_view(seq, i, terminal_key=self.terminal_key)
            samples = decision_transitions(view, decision, self.hold, self.gamma, new_from)
            if samples.shape[0]:                       # TensorDict.numel() is 1 when empty
                rb.extend(samples)
        self._tail = seq[:, -(self.hold - 1):]

    def critic_levels(self, gamma: float) -> list[float]:
        """``mean(reward) / (1 - gamma ** hold)`` of each follower's buffer (a sample's reward is the
        discounted sum over its ``hold`` steps): where its critics should start."""
        return [float(rb[: len(rb)]["next", "reward"].mean()) / (1.0 - gamma ** self.hold) for rb in self.buffers]

    def __len__(self) -> int:
        return len(self.buffers)


class FollowerTeam(FollowerBuffers):
    """``N`` SAC learners and ``N`` prioritised buffers; ``update()`` does one step of each, one after the other."""

    def __init__(self, n_followers: int, obs_dim: int, *, hidden: int = 256, gamma: float = 0.99,
                 tau: float = 0.005, actor_lr: float = 3e-5, critic_lr: float = 3e-4, alpha_lr: float = 3e-4,
                 alpha_init: float = 1.0, target_entropy: float = -1.5, batch_size: int = 128,
                 buffer_size: int = 800_000, per_alpha: float = 0.6, beta: BetaSchedule | None = None,
                 per_eps: float = 1e-6, actor_init_scale: float = 1.0, critic: str = "mlp", hold: int = 1,
                 terminal_key=None, device=None):
        super().__init__(n_followers, obs_dim, gamma=gamma, batch_size=batch_size, buffer_size=buffer_size,
                         per_alpha=per_alpha, beta=beta, per_eps=per_eps, hold=hold, terminal_key=terminal_key,
                         device=device)
        self.agents: list[SACAgent] = []
        for _ in range(n_followers):
            agent = make_sac_agent(obs_dim, 2, hidden=hidden, gamma=gamma, tau=tau, actor_lr=actor_lr,
                                   critic_lr=critic_lr, alpha=alpha_init, learn_alpha=True, alpha_lr=alpha_lr,
                                   target_entropy=target_entropy, critic=critic, loss_cls=CriticWeightedSACLoss,
                                   device=device)
            if actor_init_scale != 1.0:
                scale_last_layer(agent.actor, actor_init_scale)
            self.agents.append(agent)
        self.policy = FollowerPolicy([a.actor for a in self.agents])

    def update(self, step: int, *, critic_only: bool = False) -> list[dict[str, torch.Tensor]]:
        """One optimisation step of every follower; priorities are refreshed right after each."""
        out = []
        for agent, rb in zip(self.agents, self.buffers):
            self.beta.apply(rb, step)
            batch = rb.sample()
            out.append(agent.update(batch, critic_only=critic_only))
            rb.update_tensordict_priority(batch)
        return out

    def init_critics_from_data(self, gamma: float) -> list[float]:
        """Start each follower's critics at its :meth:`critic_levels`."""
        levels = self.critic_levels(gamma)
        for agent, level in zip(self.agents, levels):
            agent.set_critic_bias(level)
        return levels

    def actor_states(self) -> list[dict[str, torch.Tensor]]:
        """Each follower's actor weights (on the CPU), as :func:`load_follower_policy` reads them."""
        return [{k: v.detach().cpu() for k, v in a.actor.state_dict().items()} for a in self.agents]

    def load_actor_states(self, states: list[dict[str, torch.Tensor]]) -> None:
        """Set each follower's actor weights (as :meth:`actor_states` gives them)."""
        for agent, sd in zip(self.agents, states):
            agent.actor.load_state_dict(sd)

    def state_dict(self) -> dict:
        return {"agents": [a.state_dict() for a in self.agents]}

    def load_state_dict(self, state: dict) -> None:
        for agent, s in zip(self.agents, state["agents"]):
            agent.load_state_dict(s)


def scale_last_layer(actor: nn.Module, scale: float) -> None:
    """Shrink the actor's output layer (of every follower, if stacked) so the residual starts near zero
    (deterministic action tanh(loc))."""
    last = [m for m in actor.modules() if isinstance(m, (nn.Linear, StackedLinear))][-1]
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.mul_(scale)


SHIPPED_FOLLOWERS = Path(__file__).resolve().parent.parent / "assets"


def link_tag(control) -> str:
    """The link stack of a ``ControlConfig`` as a file-name suffix: ``"_kalman_plan_dob"`` for the ``kalman``
    estimator over the leader's plan with the disturbance observer, ``""`` for none of them (docs/link.md)."""
    parts = ([] if control.leader_estimator == "none" else [control.leader_estimator])
    parts += (["plan"] if control.leader_plan else []) + (["dob"] if control.disturbance_observer else [])
    return "".join(f"_{p}" for p in parts)


def gains_tag(control, dt: float) -> str:
    """The feedback gains of a ``ControlConfig`` as a file-name suffix: ``""`` for the paper's, ``"_deadbeat"`` for
    :func:`~hhypidrl.control.deadbeat_gains`, else ``"_kp<K_p>_kd<K_d>"`` (docs/gains.md)."""
    from ..control import gains_name
    name = gains_name(control.kp, control.kd, dt)
    return f"_kp{control.kp:g}_kd{control.kd:g}" if name is None else "" if name == "paper" else f"_{name}"


def shipped_followers_path(formation: str = "triangle", leader: str = "shipped", disturbance: str = "nominal",
                           follower_accel: float | None = None, link: str = "") -> Path:
    """Where the follower residual shipped for ``formation`` behind ``leader`` lives: the paper leader's
    ``assets/followers_<formation>.pt``, the formation-aware leader's ``assets/followers_<formation>_fa.pt``; one
    trained under a disturbance preset other than ``nominal`` has the preset's name appended
    (``followers_<formation>_fa_disturbed.pt``), one for followers limited to ``follower_accel`` m/s^2 the limit
    (``followers_<formation>_fa_a3.pt``), one on a link stack its :func:`link_tag`
    (``followers_<formation>_fa_disturbed_kalman_plan_dob.pt``)."""
    from .leader import accel_tag
    suffix = ("_fa" if leader == "formation-aware" else "") + ("" if disturbance == "nominal" else f"_{disturbance}")
    suffix += accel_tag(follower_accel) + link
    return SHIPPED_FOLLOWERS / f"followers_{formation}{suffix}.pt"


def follower_policy_state(team, *, hidden: int, env_config, meta: dict | None = None) -> dict:
    """A small, self-describing file: each follower's actor weights and the env config trained on
    (the same for both learners, ``team`` a :class:`FollowerTeam` or a ``BatchedFollowerTeam``)."""
    return {"actors": team.actor_states(), "hidden": hidden, "obs_dim": team.obs_dim,
            "env_config": env_config.to_dict(), "meta": meta or {}}


def load_follower_policy(path: str | Path, device=None) -> FollowerPolicy:
    """Load the joint follower policy (reads ``("followers", "observation")``, writes the residual), with the
    env config it was trained on as ``policy.env_config``; a formation-general file (``shared``) gives its
    :class:`~.general.SharedFollowerPolicy`."""
    state = load_checkpoint(path, "followers", hint="train one with recipes/sac_followers_per.py")
    if state.get("shared"):
        from .general import shared_policy
        return shared_policy(state, device)
    actors = []
    for sd in state["actors"]:
        actor = make_actor(state["obs_dim"], 2, state["hidden"], device=device)
        actor.load_state_dict(sd)
        actors.append(actor.eval())
    return FollowerPolicy(actors, env_config=state.get("env_config"))
